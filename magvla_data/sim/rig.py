"""The simulated rig: phantom, robot and cargo physics, two magnet-carrying manipulators, two haptic devices, the
microscope camera, all on one simulated master clock.

    SimRig.step()  (one physics step, 1 / physics_hz)
      ├─ manipulators integrate their speed/acceleration-limited motion and publish 25 ms position reports
      ├─ magnets follow the manipulators: magnet_xy_um = mount_origin_um + position_ticks[:2] * um_per_tick
      ├─ World.step: field, force, orientation, contacts
      └─ GroundTruth.update: contact, phase, approach / transport success and their times

The control loop (``TeleopLoop``) runs every ``physics_hz / control_hz`` steps and the camera every
``physics_hz / 30`` steps; ``run_episode`` in ``episode.py`` chains them with the scripted operator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from magvla_data.contract import ARMS, check_task
from magvla_data.errors import ConfigError
from magvla_data.rig.teleop import ArmMapping, ArmMappingConfig, TeleopLoop
from magvla_data.sim.devices import SimCamera, SimClock, SimHaptic, SimManipulator, SimManipulatorConfig
from magvla_data.sim.magnets import MagnetConfig, field_and_gradient_at
from magvla_data.sim.phantom import Phantom, PhantomConfig, build_phantom
from magvla_data.sim.physics import World, WorldConfig
from magvla_data.sim.render import RenderConfig, Renderer
from magvla_data.vec import norm

APPROACH, TRANSPORT = 0, 1


@dataclass(frozen=True)
class GroundTruthConfig:
    """When the robot counts as engaged with the cargo.

    Args:
        contact_tol_um: Surface gap below which robot and cargo are in contact, um.
        engage_hold_s: Contact must last this long (with short breaks tolerated) to count as engagement, s.
        engage_cargo_move_um: ...and the cargo must have moved this far since the contact began, um.
        contact_break_s: Contact breaks shorter than this do not reset the engagement timer, s.
    """

    contact_tol_um: float = 6.0
    engage_hold_s: float = 0.3
    engage_cargo_move_um: float = 40.0
    contact_break_s: float = 0.2

    def __post_init__(self) -> None:
        for f in ("contact_tol_um", "engage_hold_s", "engage_cargo_move_um", "contact_break_s"):
            if not getattr(self, f) > 0:
                raise ConfigError(f"GroundTruthConfig.{f} must be > 0, got {getattr(self, f)!r}")


@dataclass
class GroundTruth:
    """Online ground truth: phase is approach until the robot has engaged the cargo and the cargo moves with it.

    ``approach_time_s`` is the time of engagement from the episode start; ``transport_time_s`` the time from
    engagement until the cargo's centre first lies in the goal region.
    """

    config: GroundTruthConfig
    phase: int = APPROACH
    contact: bool = False
    approach_success: bool = False
    transport_success: bool = False
    approach_time_s: float | None = None
    transport_time_s: float | None = None
    _contact_since_s: float | None = None
    _last_contact_s: float = -math.inf
    _cargo_at_contact: np.ndarray | None = None

    @property
    def success_time_s(self) -> float | None:
        """Time from the episode start at which the cargo first entered the goal, or None."""
        if self.approach_time_s is None or self.transport_time_s is None:
            return None
        return self.approach_time_s + self.transport_time_s

    def held_in_goal(self, t_s: float, hold_s: float) -> bool:
        """The cargo entered the goal at least ``hold_s`` before ``t_s`` (the end of an episode, trial or takeover)."""
        success_at = self.success_time_s
        return success_at is not None and t_s - success_at >= hold_s

    def update(self, t_s: float, contact: bool, cargo_xy_um: np.ndarray, cargo_in_goal: bool) -> None:
        cfg = self.config
        self.contact = contact
        if contact:
            if self._contact_since_s is None or t_s - self._last_contact_s > cfg.contact_break_s:
                self._contact_since_s = t_s
                self._cargo_at_contact = cargo_xy_um.copy()
            self._last_contact_s = t_s
        if self.phase == APPROACH and self._contact_since_s is not None and self._cargo_at_contact is not None:
            held = (
                t_s - self._contact_since_s >= cfg.engage_hold_s and t_s - self._last_contact_s <= cfg.contact_break_s
            )
            moved = norm(cargo_xy_um - self._cargo_at_contact) >= cfg.engage_cargo_move_um
            if held and moved:
                self.phase = TRANSPORT
                self.approach_success = True
                self.approach_time_s = t_s
        if self.phase == TRANSPORT and not self.transport_success and cargo_in_goal:
            self.transport_success = True
            self.transport_time_s = t_s - (self.approach_time_s or 0.0)


@dataclass(frozen=True)
class SimRigConfig:
    """Everything that defines a simulated session.

    Args:
        task: "A", "B" or "C".
        seed: Seed of the initial placements (and of nothing else in the rig: the operator has its own).
        control_hz: Teleoperation control-loop rate in Hz (divides physics_hz).
        phantom: Channel dimensions.
        world: Robot, cargo and integrator parameters.
        magnet: Both magnets (the rig carries two identical ones).
        manipulator: Both simulated uMp's dynamics (``um_per_tick`` is recorded in the metadata).
        mount_origin_um: Per arm (left, right), the phantom position (um) of manipulator tick (0, 0).
        mapping: Per arm (left, right), the haptic -> manipulator mapping and its limits.
        render: Microscope appearance.
        ground_truth: Engagement rule.
    """

    task: str = "A"
    seed: int = 0
    control_hz: float = 120.0
    phantom: PhantomConfig = field(default_factory=PhantomConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    magnet: MagnetConfig = field(default_factory=MagnetConfig)
    manipulator: SimManipulatorConfig = field(default_factory=SimManipulatorConfig)
    mount_origin_um: tuple[tuple[float, float], tuple[float, float]] = (
        (-9000.0, -7600.0),
        (-4000.0, -7600.0),
    )
    mapping: tuple[ArmMappingConfig, ArmMappingConfig] = (ArmMappingConfig(), ArmMappingConfig())
    render: RenderConfig = field(default_factory=RenderConfig)
    ground_truth: GroundTruthConfig = field(default_factory=GroundTruthConfig)

    def __post_init__(self) -> None:
        check_task(self.task, "SimRigConfig.task")
        ratio = self.world.physics_hz / self.control_hz
        if self.control_hz < 100 or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError("SimRigConfig.control_hz must be >= 100 and divide world.physics_hz")
        cam_ratio = self.world.physics_hz / 30.0
        if abs(cam_ratio - round(cam_ratio)) > 1e-9:
            raise ConfigError("SimRigConfig.world.physics_hz must be a multiple of the camera's 30 Hz")


class SimRig:
    """One simulated episode's world and devices."""

    def __init__(self, config: SimRigConfig) -> None:
        self.config = config
        self.phantom: Phantom = build_phantom(config.task, config.phantom)
        self.clock = SimClock()
        rng = np.random.default_rng([config.seed, ord(config.task)])
        robot_xy, cargo_xy, magnets_xy = self._initial_layout(rng)
        self.mount_origin_um = np.asarray(config.mount_origin_um, dtype=float)  # (2, 2)
        self._mount_origin = self.mount_origin_um.tolist()
        upt = config.manipulator.um_per_tick
        self.manipulators = tuple(
            SimManipulator(
                f"{arm}_manipulator",
                self.clock,
                np.array([*((magnets_xy[i] - self.mount_origin_um[i]) / upt), 5000.0]),
                config.manipulator,
            )
            for i, arm in enumerate(ARMS)
        )
        self.haptics = tuple(SimHaptic(f"{arm}_touch", self.clock) for arm in ARMS)
        b, _ = field_and_gradient_at(
            np.array([robot_xy[0] * 1e-6, robot_xy[1] * 1e-6, 0.0]),
            np.array([[*(magnets_xy[i] * 1e-6), config.magnet.height_um * 1e-6] for i in range(2)]),
            np.stack([config.magnet.moment_am2] * 2),
        )
        angle = math.atan2(b[1], b[0])
        self.world = World(self.phantom, config.world, (config.magnet, config.magnet), robot_xy, angle, cargo_xy)
        self.mappings = tuple(
            ArmMapping.start(config.mapping[i], self.manipulators[i].read().position_ticks) for i in range(2)
        )
        self.teleop = TeleopLoop(self.haptics, self.manipulators, self.mappings)  # type: ignore[arg-type]
        self.ground_truth = GroundTruth(config.ground_truth)
        self._renderer: Renderer | None = None
        self.camera = SimCamera("microscope", self.clock, self.render)
        self.steps = 0
        self.steps_per_control = round(config.world.physics_hz / config.control_hz)
        self.steps_per_frame = round(config.world.physics_hz / 30.0)

    def _initial_layout(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        path = self.phantom.centreline
        half = self.config.phantom.channel_width_um / 2.0
        w = self.config.world

        def on_path(s: float, lateral: float) -> np.ndarray:
            t = path.tangent_at(s)
            left = np.array([t[1], -t[0]])  # left of the heading in a y-down frame
            return path.point_at(s) + left * lateral

        robot_s = rng.uniform(250.0, 450.0)
        robot_xy = on_path(robot_s, rng.uniform(-1, 1) * (half - w.robot_length_um / 2 - 20))
        cargo_xy = on_path(robot_s + rng.uniform(600.0, 950.0), rng.uniform(-1, 1) * (half - w.cargo_radius_um - 60))
        heading = path.tangent_at(robot_s)
        base = math.atan2(heading[1], heading[0])
        magnets = []
        for sign in (-1.0, 1.0):  # left magnet upstream, right magnet downstream
            bearing = base + (0.0 if sign > 0 else math.pi) + rng.uniform(-0.9, 0.9)
            dist = rng.uniform(7500.0, 9000.0)
            magnets.append(robot_xy + dist * np.array([math.cos(bearing), math.sin(bearing)]))
        return robot_xy, cargo_xy, np.stack(magnets)

    # -- state ---------------------------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self.clock.now_s

    def magnets_xy_um(self) -> np.ndarray:
        """(2, 2) true in-plane magnet centres in um (left, right)."""
        upt = self.config.manipulator.um_per_tick
        (ox0, oy0), (ox1, oy1) = self._mount_origin
        x0, y0 = self.manipulators[0].position_ticks[:2].tolist()
        x1, y1 = self.manipulators[1].position_ticks[:2].tolist()
        return np.array([[ox0 + x0 * upt, oy0 + y0 * upt], [ox1 + x1 * upt, oy1 + y1 * upt]])  # in scalars: a hot path

    def ticks_for_magnet(self, arm: int, magnet_xy_um: np.ndarray) -> np.ndarray:
        """Manipulator (x, y) ticks that put magnet ``arm`` at ``magnet_xy_um``."""
        return (np.asarray(magnet_xy_um) - self.mount_origin_um[arm]) / self.config.manipulator.um_per_tick

    def restart_teleop(self) -> None:
        """Anchor both haptic mappings at the arms' current positions (a takeover after other control)."""
        self.mappings = tuple(
            ArmMapping.start(self.config.mapping[i], self.manipulators[i].read().position_ticks) for i in range(2)
        )
        self.teleop = TeleopLoop(self.haptics, self.manipulators, self.mappings)  # type: ignore[arg-type]

    # -- stepping ------------------------------------------------------------------------------------------------
    def step(self) -> None:
        """Advance one physics step."""
        dt = self.world.dt_s
        self.clock.advance(dt)
        for m in self.manipulators:
            m.advance(dt)
        self.world.step(self.magnets_xy_um())
        self.steps += 1
        cargo = np.array(self.world.cargo.position)
        self.ground_truth.update(
            self.t_s,
            self.world.robot_cargo_gap_um() <= self.config.ground_truth.contact_tol_um,
            cargo,
            self.phantom.in_goal(cargo),
        )

    @property
    def control_due(self) -> bool:
        return self.steps % self.steps_per_control == 0

    @property
    def frame_due(self) -> bool:
        return self.steps % self.steps_per_frame == 0

    # -- camera --------------------------------------------------------------------------------------------------
    @property
    def renderer(self) -> Renderer:
        if self._renderer is None:
            w = self.config.world
            self._renderer = Renderer(
                self.phantom, self.config.render, w.robot_length_um, w.robot_width_um, w.cargo_radius_um
            )
        return self._renderer

    def extra_camera(self) -> SimCamera:
        """A second microscope on the same scene with its own renderer, so its sensor-noise draws leave the rig's
        own frames (``render``, ``camera``) exactly as they would be without it (a rollout that records)."""
        w = self.config.world
        renderer = Renderer(self.phantom, self.config.render, w.robot_length_um, w.robot_width_um, w.cargo_radius_um)

        def render() -> np.ndarray:
            world = self.world
            return renderer.render(
                np.array(world.robot.position), float(world.robot.angle), np.array(world.cargo.position)
            )

        return SimCamera("microscope", self.clock, render)

    def render(self) -> np.ndarray:
        return self.renderer.render(
            np.array(self.world.robot.position),
            float(self.world.robot.angle),
            np.array(self.world.cargo.position),
        )
