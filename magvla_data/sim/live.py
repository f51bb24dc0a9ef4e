"""The simulated rig on the wall clock, for tools that drive it step by step (LeRobot's ``lerobot-record``,
``-teleoperate`` and ``-replay`` through the ``magvla_sim`` robot and ``magvla_scripted`` teleoperator plugins).

    caller's loop (e.g. 30 Hz) ──► LiveSim.observe(): physics catches up with the wall clock, state (4,) ticks
                                    and the microscope frame (H, W, 3) RGB
                               ──► ScriptedHands.action(): the scripted operator moves the simulated Touch
                                    devices, the rig's own teleop mapping (clutch, gain, limits) turns them into
                                    deltas (4,) ticks
                               ──► LiveSim.apply(deltas): each arm through the rig's workspace and speed limits
                                    (``teleop.limit_target``), then to the manipulators

Actions are deltas, ticks per step, like magvla datasets' ``action`` (next state - state): x_left, y_left,
x_right, y_right. A robot and a teleoperator in one process meet through ``register`` / ``lookup`` by name.
After the cargo has stayed in the goal for ``hold_s`` the scene starts again with the next seed (a new layout),
so a multi-episode recording gets one task instance per episode.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from magvla_data.contract import CAMERA_FPS, check_task
from magvla_data.errors import ConfigError
from magvla_data.pacing import caller_dt_s
from magvla_data.rig.limits import arm_state_ticks
from magvla_data.rig.teleop import move_arms
from magvla_data.sim.operator import ScriptedOperator, style_for
from magvla_data.sim.rig import SimRig, SimRigConfig

_REGISTRY: dict[str, LiveSim] = {}


@dataclass(frozen=True)
class LiveSimConfig:
    """A simulated rig driven on the wall clock.

    Args:
        task: "A", "B" or "C".
        seed: Seed of the first layout (each new scene takes the next).
        hold_s: Seconds the cargo stays in the goal before the scene starts again.
        max_catch_up_s: Most simulated time one call advances (a stalled caller does not make the physics jump).
    """

    task: str = "A"
    seed: int = 0
    hold_s: float = 1.0
    max_catch_up_s: float = 0.25

    def __post_init__(self) -> None:
        check_task(self.task, "task")
        if not self.hold_s > 0 or not self.max_catch_up_s > 0:
            raise ConfigError("hold_s and max_catch_up_s must be > 0")


class LiveSim:
    """One simulated rig whose physics follows the wall clock (``clock``, seconds)."""

    def __init__(self, config: LiveSimConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.clock = clock
        self.scene = 0
        self.rig = SimRig(SimRigConfig(task=config.task, seed=config.seed))
        self._t0 = clock()
        self._last_apply: float | None = None

    @property
    def seed(self) -> int:
        return self.config.seed + self.scene

    def catch_up(self) -> None:
        """Advance the physics to the wall clock (at most ``max_catch_up_s``); start a new scene after success."""
        target = self.clock() - self._t0
        rig = self.rig
        if target - rig.t_s > self.config.max_catch_up_s:  # the caller stalled: do not jump, shift the origin
            self._t0 += target - rig.t_s - self.config.max_catch_up_s
            target = rig.t_s + self.config.max_catch_up_s
        while rig.t_s + rig.world.dt_s <= target:
            rig.step()
        success = rig.ground_truth.success_time_s
        if success is not None and rig.t_s - success >= self.config.hold_s:
            self.scene += 1
            self.rig = SimRig(SimRigConfig(task=self.config.task, seed=self.seed))
            self._t0 = self.clock()

    def state_ticks(self) -> np.ndarray:
        """(4,) x_left, y_left, x_right, y_right in ticks."""
        return arm_state_ticks(self.rig.manipulators)

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        """Catch up, then the state (4,) ticks and the microscope frame (H, W, 3) uint8 RGB."""
        self.catch_up()
        return self.state_ticks(), self.rig.render()

    def apply(self, delta_ticks: np.ndarray, dt_s: float | None = None) -> np.ndarray:
        """Move each arm by its delta (4,) ticks through the rig's workspace and speed limits; the delta applied.

        ``dt_s`` is the step the speed limit applies to (default: the time since the previous call, at most
        0.1 s). NaN counts as 0.
        """
        now = self.clock()
        if dt_s is None:
            dt_s = caller_dt_s(now, self._last_apply, first_s=1 / CAMERA_FPS)
        self._last_apply = now
        return move_arms(self.rig.manipulators, self.rig.config.mapping, delta_ticks, dt_s)


class ScriptedHands:
    """The scripted operator of a ``LiveSim`` as a teleoperator: deltas (4,) ticks per call.

    It moves the simulated Touch devices like the operator of ``magvla record``, and the rig's teleop mapping
    (clutch, gain, deadband, workspace and speed limits) turns the hands into the arms' moves. A new scene (new
    layout) gets a new operator.
    """

    def __init__(self, sim: LiveSim, style: str | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.sim = sim
        self.style_name = style
        self.clock = clock
        self._rig: SimRig | None = None
        self._operator: ScriptedOperator | None = None
        self._last: float | None = None

    def action(self) -> np.ndarray:
        rig = self.sim.rig
        if rig is not self._rig:  # a new scene
            self._rig = rig
            self._operator = ScriptedOperator(rig, self.sim.seed, style_for(self.sim.seed, self.style_name))
            self._last = None
        now = self.clock()
        dt = caller_dt_s(now, self._last, first_s=1 / CAMERA_FPS)
        self._last = now
        assert self._operator is not None
        self._operator.act(dt)
        out = np.zeros((2, 2))
        for arm, (haptic, mapping) in enumerate(zip(rig.haptics, rig.mappings, strict=True)):
            sample = haptic.read()
            cmd = mapping.update(sample.position_mm, sample.buttons, dt)
            if cmd.engaged:
                out[arm] = cmd.delta_ticks
        return out.reshape(4)


def register(name: str, sim: LiveSim) -> None:
    """Make ``sim`` findable by a teleoperator in this process."""
    _REGISTRY[name] = sim


def unregister(name: str, sim: LiveSim) -> None:
    if _REGISTRY.get(name) is sim:
        del _REGISTRY[name]


def lookup(name: str) -> LiveSim | None:
    return _REGISTRY.get(name)
