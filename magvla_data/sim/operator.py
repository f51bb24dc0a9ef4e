"""Scripted bimanual operator: moves the two simulated HAPTIC devices, never the manipulators.

What it sees is the ground-truth scene delayed by its reaction time and blurred by perception noise, like a person
watching the microscope. What it does goes through the same haptic -> manipulator mapping as a person's hands.

Strategy (one line, two magnets): to move the robot along a direction u, the right hand puts its magnet ahead of
the robot at in-plane distance ``d_pull`` and the left hand puts its magnet behind at ``d_pull + push_gap_um``.
The robot aligns with the stronger (pulling) magnet's field; the weaker magnet behind then pushes it along u.
``d_pull`` sets the speed: the operator starts from the rig's calibrated speed-distance curve (its "experience")
and corrects it from the speed it sees.

    approach:  steer to the point behind the cargo (on the side away from the goal), slow down on arrival
    transport: push the cargo towards a look-ahead point on the channel centreline, steering to keep the
               robot behind the cargo's centre; if the cargo is lost, go back to approach

Human-like variability comes from the style: hand smoothing, tremor, reaction delay, pauses, corrections
(a slip of the hand that is then corrected) and re-clutching when the hand drifts off the device's centre.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from magvla_data.errors import BadInput, ConfigError
from magvla_data.sim.physics import Calibration, single_magnet_force_n
from magvla_data.sim.rig import SimRig
from magvla_data.vec import clamp, norm

TOUCH_WORKSPACE_MM = np.array([80.0, 60.0, 35.0])  # half-extents of the Geomagic Touch workspace (x, y, z)


@dataclass(frozen=True)
class OperatorStyle:
    """How one simulated person operates.

    Args:
        name: Style id.
        speed_um_s: Robot speed aimed for while transporting, um/s.
        approach_speed_um_s: Robot speed aimed for while approaching, um/s.
        hand_tau_s: Time constant of the hand following its intention, s.
        reaction_delay_s: Delay of what the operator sees, s.
        tremor_mm: Standard deviation of hand tremor, mm.
        pause_rate_hz: Rate of pauses (hand held still), per second.
        pause_s: Duration range of a pause, s.
        correction_rate_hz: Rate of hand slips that are then corrected, per second.
        slip_mm: Size of a slip, mm.
        reclutch_radius_mm: The operator re-clutches when the hand is this far from the device centre, mm.
        lookahead_um: Look-ahead along the centreline when pushing, um.
    """

    name: str
    speed_um_s: float
    approach_speed_um_s: float
    hand_tau_s: float
    reaction_delay_s: float
    tremor_mm: float
    pause_rate_hz: float
    pause_s: tuple[float, float]
    correction_rate_hz: float
    slip_mm: float
    reclutch_radius_mm: float
    lookahead_um: float

    def __post_init__(self) -> None:
        for f in ("speed_um_s", "approach_speed_um_s", "hand_tau_s", "reclutch_radius_mm", "lookahead_um"):
            if not getattr(self, f) > 0:
                raise ConfigError(f"OperatorStyle.{f} must be > 0, got {getattr(self, f)!r}")
        for f in ("reaction_delay_s", "tremor_mm", "pause_rate_hz", "correction_rate_hz", "slip_mm"):
            if getattr(self, f) < 0:
                raise ConfigError(f"OperatorStyle.{f} must be >= 0, got {getattr(self, f)!r}")
        if not 0 <= self.pause_s[0] <= self.pause_s[1]:
            raise ConfigError("OperatorStyle.pause_s must be an increasing (min, max) pair >= 0")


STYLES: dict[str, OperatorStyle] = {
    "steady": OperatorStyle("steady", 240.0, 200.0, 0.12, 0.15, 0.03, 0.02, (0.3, 0.8), 0.02, 1.0, 45.0, 450.0),
    "cautious": OperatorStyle("cautious", 160.0, 130.0, 0.25, 0.3, 0.05, 0.08, (0.5, 1.5), 0.03, 1.0, 40.0, 400.0),
    "hasty": OperatorStyle("hasty", 320.0, 260.0, 0.08, 0.12, 0.10, 0.03, (0.2, 0.5), 0.10, 2.0, 50.0, 500.0),
    "reclutcher": OperatorStyle("reclutcher", 220.0, 180.0, 0.15, 0.2, 0.05, 0.04, (0.3, 1.0), 0.04, 1.5, 18.0, 450.0),
}


def style_for(seed: int, name: str | None = None) -> OperatorStyle:
    """The named style, or one drawn from the seed."""
    if name is not None:
        if name not in STYLES:
            raise BadInput(f"unknown operator style {name!r}; choose one of {', '.join(STYLES)}")
        return STYLES[name]
    keys = sorted(STYLES)
    return STYLES[keys[int(np.random.default_rng([seed, 7]).integers(len(keys)))]]


@dataclass(frozen=True)
class OperatorParams:
    """Strategy constants shared by all styles.

    Args:
        push_gap_um: Extra in-plane distance of the pushing magnet behind the robot, um.
        d_pull_range_um: Range of the pulling magnet's in-plane distance, um (monotonic part of the force curve).
        perception_noise_um: Standard deviation of the seen positions, um.
        engage_gap_um: Robot-to-cargo-surface gap at which the operator starts pushing, um.
        lost_gap_um: Gap at which the operator decides it lost the cargo, um.
        max_turn_deg_s: Fastest the operator turns the line of the two magnets, degrees per second.
    """

    push_gap_um: float = 1800.0
    d_pull_range_um: tuple[float, float] = (2800.0, 6000.0)
    perception_noise_um: float = 4.0
    engage_gap_um: float = 40.0
    lost_gap_um: float = 220.0
    max_turn_deg_s: float = 20.0


class ScriptedOperator:
    """Acts on a ``SimRig``'s haptic devices once per control tick."""

    def __init__(self, rig: SimRig, seed: int, style: OperatorStyle, params: OperatorParams | None = None) -> None:
        self.rig = rig
        self.style = style
        self.params = params or OperatorParams()
        self.rng = np.random.default_rng([seed, 11])
        self.pushing = False
        self.finished = False
        self._history: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._hands = [h.position_mm.copy() for h in rig.haptics]
        self._tremor: list[np.ndarray] = [np.zeros(3), np.zeros(3)]
        self._pause_until = -1.0
        self._slip = np.zeros(3)
        self._slip_arm = 0
        self._slip_until = -1.0
        self._reclutch_until = [-1.0, -1.0]
        self._speed_gain = 1.0
        self._puller = 1  # the right magnet starts downstream
        robot0 = np.array(rig.world.robot.position)
        self._axis = _unit(rig.magnets_xy_um()[1] - robot0)
        self._delay_s = style.reaction_delay_s * float(self.rng.uniform(0.8, 1.2))
        cal = rig.world.calibration
        self._speed_curve = self._build_speed_curve(cal)
        for h in rig.haptics:
            h.set(h.position_mm, buttons=1)  # clutch engaged

    def _build_speed_curve(self, cal: Calibration) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.params.d_pull_range_um
        d = np.linspace(lo, hi, 64)
        m = self.rig.config.magnet
        mom = self.rig.config.world.robot_moment_am2
        v = np.array([cal.speed_um_s(single_magnet_force_n(x, m, mom)) for x in d])
        return d, v  # v decreasing in d over this range

    def _d_pull_for(self, speed_um_s: float) -> float:
        d, v = self._speed_curve
        return float(np.interp(speed_um_s, v[::-1], d[::-1]))

    # -- perception ------------------------------------------------------------------------------------------
    def _observe(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Delayed, noisy robot and cargo positions and the speed seen over the last ~0.3 s."""
        t = self.rig.t_s
        w = self.rig.world
        self._history.append((t, np.array(w.robot.position), np.array(w.cargo.position)))
        while len(self._history) > 2 and self._history[1][0] <= t - self._delay_s - 0.4:
            self._history.popleft()
        seen = [h for h in self._history if h[0] <= t - self._delay_s] or [self._history[0]]
        now = seen[-1]
        before = next((h for h in seen if h[0] >= now[0] - 0.3), seen[0])
        dt = now[0] - before[0]
        speed = norm(now[1] - before[1]) / dt if dt > 0.05 else 0.0
        noise = self.params.perception_noise_um
        return now[1] + self.rng.normal(0, noise, 2), now[2] + self.rng.normal(0, noise, 2), speed

    # -- decision --------------------------------------------------------------------------------------------
    def _direction_and_speed(self, robot: np.ndarray, cargo: np.ndarray) -> tuple[np.ndarray, float]:
        w = self.rig.world.config
        path = self.rig.phantom.centreline
        s_c, _ = path.project(cargo)
        ahead = path.point_at(s_c + self.style.lookahead_um)
        push_dir = _unit(ahead - cargo)
        gap = self.rig.world.robot_cargo_gap_um()  # what the operator sees as touching / not touching
        if self.pushing and gap > self.params.lost_gap_um:
            self.pushing = False
        behind = cargo - push_dir * (w.cargo_radius_um + w.robot_length_um / 2.0 + 25.0)
        if not self.pushing:
            to_b = behind - robot
            dist = norm(to_b)
            if gap < self.params.engage_gap_um and float(np.dot(cargo - robot, push_dir)) > 0:
                self.pushing = True
            else:
                speed = self.style.approach_speed_um_s * clamp(dist / 400.0, 0.35, 1.0)
                # blend towards the pushing line when close, so the robot arrives aligned
                u = _unit(to_b) if dist > 150.0 else _unit(push_dir + to_b / 150.0)
                return u, speed
        contact_point = cargo - push_dir * (w.cargo_radius_um + w.robot_length_um / 2.0 - 10.0)
        correction = (contact_point - robot) / 150.0
        size = norm(correction)
        if size > 0.7:  # never steer more than ~35 degrees off the pushing direction
            correction *= 0.7 / size
        return _unit(push_dir + correction), self.style.speed_um_s

    def _magnet_targets(
        self, robot: np.ndarray, u: np.ndarray, d_pull: float, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Both magnets on one line through the robot: the puller ahead along u, the pusher behind.

        While approaching, the magnet already on u's side pulls (with hysteresis), so reversing needs only a change
        of distances, not a swing of both magnets around the robot. While pushing the roles stay fixed (a swap
        mid-bend would drag the robot off the cargo). The line itself turns at a limited rate.
        """
        magnets = self.rig.magnets_xy_um()
        ahead = [float(np.dot(m - robot, u)) for m in magnets]
        other = 1 - self._puller
        if not self.pushing and ahead[other] > ahead[self._puller] + 1500.0:
            self._puller = other
            self._axis = -self._axis
        # rotate the line towards u by at most max_turn
        ang = math.atan2(self._axis[0] * u[1] - self._axis[1] * u[0], float(np.dot(self._axis, u)))
        max_turn = math.radians(self.params.max_turn_deg_s) * dt_s
        ang = clamp(ang, -max_turn, max_turn)
        c, s = math.cos(ang), math.sin(ang)
        self._axis = np.array([c * self._axis[0] - s * self._axis[1], s * self._axis[0] + c * self._axis[1]])
        pull = robot + self._axis * d_pull
        push = robot - self._axis * (d_pull + self.params.push_gap_um)
        return (push, pull) if self._puller == 1 else (pull, push)

    # -- acting ----------------------------------------------------------------------------------------------
    def act(self, dt_s: float) -> None:
        """Decide and move both hands for one control tick."""
        rig, st = self.rig, self.style
        t = rig.t_s
        robot, cargo, seen_speed = self._observe()
        if rig.phantom.in_goal(cargo):
            self.finished = True
        if self.finished:
            targets = [self._hands[0], self._hands[1]]
        else:
            u, v_des = self._direction_and_speed(robot, cargo)
            # speed correction from what is seen, slowly
            if seen_speed > 1.0:
                err = (v_des - seen_speed) / v_des
                self._speed_gain = clamp(self._speed_gain + 0.6 * err * dt_s, 0.6, 3.0)
            # slow down while the magnet line still has to turn (bends, corrections)
            misalign = float(np.dot(self._axis, u))
            v_des *= clamp(misalign, 0.3, 1.0) ** 2
            d_pull = self._d_pull_for(v_des * self._speed_gain)
            magnet_left, magnet_right = self._magnet_targets(robot, u, d_pull, dt_s)
            self.debug = (magnet_left, magnet_right, u, d_pull)
            targets = []
            for arm, magnet in enumerate((magnet_left, magnet_right)):
                ticks = rig.ticks_for_magnet(arm, magnet)
                targets.append(rig.mappings[arm].hand_target_for(ticks, self._hands[arm]))
        # pauses and slips
        if t >= self._pause_until and self.rng.random() < st.pause_rate_hz * dt_s:
            self._pause_until = t + float(self.rng.uniform(*st.pause_s))
        if t >= self._slip_until and self.rng.random() < st.correction_rate_hz * dt_s:
            self._slip_until = t + float(self.rng.uniform(0.3, 0.7))
            self._slip_arm = int(self.rng.integers(2))
            self._slip = self.rng.normal(0, st.slip_mm, 3) * np.array([1.0, 0.2, 1.0])
        paused = t < self._pause_until
        alpha = 1.0 - math.exp(-dt_s / st.hand_tau_s)
        for arm in range(2):
            haptic = rig.haptics[arm]
            if t < self._reclutch_until[arm]:  # clutch released: bring the hand back towards the centre
                self._hands[arm] = self._hands[arm] * (1.0 - 4.0 * dt_s)
                haptic.set(self._hands[arm], buttons=0)
                continue
            far = np.abs(self._hands[arm]) > np.minimum(st.reclutch_radius_mm, TOUCH_WORKSPACE_MM - 6.0)
            if far[[0, 2]].any() and not paused:
                self._reclutch_until[arm] = t + float(self.rng.uniform(0.3, 0.6))
                haptic.set(self._hands[arm], buttons=0)
                continue
            target = np.asarray(targets[arm], dtype=float)
            if t < self._slip_until and arm == self._slip_arm:
                target = target + self._slip
            if not paused:
                self._hands[arm] = self._hands[arm] + alpha * (target - self._hands[arm])
            # tremor: Ornstein-Uhlenbeck around the intended position (~0.1 s correlation)
            k = math.exp(-dt_s / 0.1)
            self._tremor[arm] = k * self._tremor[arm] + math.sqrt(1 - k * k) * self.rng.normal(0, st.tremor_mm, 3)
            hand = np.clip(self._hands[arm] + self._tremor[arm], -TOUCH_WORKSPACE_MM, TOUCH_WORKSPACE_MM)
            haptic.set(hand, buttons=1)


def _unit(v: np.ndarray) -> np.ndarray:
    n = norm(v)
    return v / n if n > 1e-9 else np.array([1.0, 0.0])
