"""The two robots, one code path: the devices of a magvla rig behind its interfaces (``magvla_data.rig``), the
simulator's (``magvla_sim``: stepped from ``get_observation``) or a rig config's (``magvla_rig``: the uMp drivers and
the camera, or the simulator's devices where rig.yaml says ``simulated``), every action through the rig's workspace
and speed limits."""

from __future__ import annotations

import contextlib
import os
import time
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.robots.robot import Robot

from lerobot_robot_magvla.config_magvla import MagvlaRigConfig, MagvlaSimConfig
from magvla_data.contract import (
    ROBOT_ACTION_NAMES,
    ROBOT_STATE_NAMES,
    RobotAction,
    robot_action,
    robot_action_names,
)
from magvla_data.errors import BadInput
from magvla_data.pacing import caller_dt_s
from magvla_data.rig import live_rigs
from magvla_data.rig.config import RigConfig
from magvla_data.rig.interfaces import DeviceLostError
from magvla_data.rig.limits import arm_state_ticks
from magvla_data.rig.simulated import (
    LiveSimulator,
    SimulatedCamera,
    SimulatedManipulator,
    simulated_parts,
    simulated_rig_config,
)
from magvla_data.rig.teleop import move_arms
from magvla_data.scheduling import RealtimeWatch


def _features(height: int, width: int, action: str) -> tuple[dict[str, Any], dict[str, Any]]:
    observation: dict[str, Any] = {name: float for name in ROBOT_STATE_NAMES}
    observation["microscope"] = (height, width, 3)
    return observation, {name: float for name in robot_action_names(action)}


def _action_delta(action: dict[str, Any], kind: str, state_ticks: np.ndarray) -> np.ndarray:
    """The move (4,) ticks ``action`` asks for: its deltas, or its targets less where the arms are (``state_ticks``).

    The robot's own kind first; an action of the other kind is taken too (a delta teleoperator on a position robot).
    """
    kinds = sorted(RobotAction, key=lambda k: k != kind)
    for k in kinds:
        names = robot_action_names(k)
        if all(n in action for n in names):
            values = np.array([float(action[n]) for n in names])
            return values - state_ticks if k is RobotAction.POSITION else values
    names = robot_action_names(kind)
    missing = [n for n in names if n not in action]
    raise BadInput(
        f"magvla action lacks {', '.join(missing)} (expects {', '.join(ROBOT_ACTION_NAMES)}, ticks per step, "
        f"or {', '.join(ROBOT_STATE_NAMES)}, target ticks)"
    )


class _RigRobot(live_rigs.Precalibrated, Robot):
    """What both robots are: two arms and the microscope of a rig config, opened by ``_open``.

    Every action passes the rig's workspace and speed limits (each arm's mapping in the rig config); a lost device
    stops both arms and raises. ``MAGVLA_OBSERVATION_TRACE`` (benchmarks/lerobot_record.py, the dagger test): a file
    that gets every observation's capture time (ns, monotonic) and the arms' state (ticks), a line each.
    """

    rig_config: RigConfig

    def __init__(self, config: Any) -> None:
        super().__init__(config)
        self.config = config
        self.manipulators: tuple[Any, ...] = ()
        self.camera: Any = None
        self.simulator: LiveSimulator | None = None
        self._last_action: float | None = None
        self._trace: Any = None
        self._scheduling: RealtimeWatch  # made at connect(): it leaves the threads real-time by then as they are

    @property
    def _name(self) -> str:
        """The name a teleoperator in this process finds this rig by."""
        raise NotImplementedError

    def _open(self) -> None:
        """Open the devices: ``manipulators``, ``camera`` and (where any is simulated) ``simulator``."""
        raise NotImplementedError

    @property
    def cameras(self) -> dict[str, Any]:
        """The microscope (LeRobot sizes its image writers by the number of cameras)."""
        return {"microscope": self.camera}

    @cached_property
    def _feature_maps(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """(observation, action) features: of the rig config's camera and the action kind, fixed at construction."""
        return _features(self.rig_config.camera.height, self.rig_config.camera.width, self.config.action)

    @property
    def observation_features(self) -> dict[str, Any]:
        return self._feature_maps[0]

    @property
    def action_features(self) -> dict[str, Any]:
        return self._feature_maps[1]

    @property
    def is_connected(self) -> bool:
        return bool(self.manipulators) and self.camera is not None

    def connect(self, calibrate: bool = True) -> None:
        if self.is_connected:
            raise RuntimeError(f"{self} is already connected")
        try:
            self._open()
        except BaseException:
            self._close_devices()
            raise
        live_rigs.register(self._name, self.manipulators, self.simulator)
        trace = os.environ.get("MAGVLA_OBSERVATION_TRACE")
        self._trace = open(trace, "a", buffering=1) if trace else None  # noqa: SIM115 - closed in disconnect
        self._scheduling = RealtimeWatch()  # LeRobot's encoders, opened after this, as root: magvla_data.scheduling

    def get_observation(self) -> dict[str, Any]:
        if not self.is_connected:
            raise RuntimeError(f"{self} is not connected")
        self._scheduling.check()
        frame = self.camera.read()  # the simulator's: the physics caught up with the wall clock first
        state = arm_state_ticks(self.manipulators)  # the arms as the frame shows them (or newer)
        if self._trace is not None:
            self._trace.write(" ".join([str(time.monotonic_ns()), *(f"{v:.1f}" for v in state)]) + "\n")
        return {**{n: float(v) for n, v in zip(ROBOT_STATE_NAMES, state, strict=True)}, "microscope": frame.image}

    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        if not self.is_connected:
            raise RuntimeError(f"{self} is not connected")
        now = (self.simulator.clock_ns() if self.simulator is not None else time.monotonic_ns()) / 1e9  # the rig's
        dt = caller_dt_s(now, self._last_action, first_s=1 / self.rig_config.camera.fps)  # master clock
        self._last_action = now
        try:
            state = arm_state_ticks(self.manipulators)
            delta = _action_delta(action, self.config.action, state)
            applied = move_arms(self.manipulators, self.rig_config.mapping, delta, dt)
        except DeviceLostError:
            for m in self.manipulators:
                with contextlib.suppress(Exception):
                    m.stop()
            raise
        return robot_action(self.config.action, state, applied)  # what was commanded, in the robot's kind

    def _close_devices(self) -> None:
        for m in self.manipulators:
            with contextlib.suppress(Exception):
                m.stop()
        for device in (self.camera, *self.manipulators):
            if device is not None:
                with contextlib.suppress(Exception):
                    device.close()
        if self.simulator is not None:
            self.simulator.close()
        self.manipulators, self.camera, self.simulator = (), None, None

    def disconnect(self) -> None:
        live_rigs.unregister(self._name)
        self._close_devices()
        if self._trace is not None:
            self._trace.close()
            self._trace = None


class MagvlaSim(_RigRobot):
    """The simulated rig (``--robot.type=magvla_sim``): the simulator's devices, stepped from ``get_observation``
    (the physics follows the wall clock), the next layout (seed + 1) ``hold_s`` after each success."""

    config_class = MagvlaSimConfig
    name = "magvla_sim"

    def __init__(self, config: MagvlaSimConfig) -> None:
        super().__init__(config)
        self.rig_config = simulated_rig_config(config.task, config.seed, config.hold_s)

    @property
    def _name(self) -> str:
        return self.config.sim_name

    def _open(self) -> None:
        sim = LiveSimulator(self.rig_config, operator=False, next_scene_after_s=self.config.hold_s)
        self.simulator = sim
        self.manipulators = (SimulatedManipulator(sim, 0), SimulatedManipulator(sim, 1))
        self.camera = SimulatedCamera(sim, paced=False)  # LeRobot's loop paces the observations


class MagvlaRig(_RigRobot):
    """The lab rig (``--robot.type=magvla_rig``): both uMp and the microscope camera, from a magvla rig config; where
    rig.yaml says ``simulated``, the simulator's (on the wall clock, in its own thread)."""

    config_class = MagvlaRigConfig
    name = "magvla_rig"

    def __init__(self, config: MagvlaRigConfig) -> None:
        super().__init__(config)
        from magvla_data.rig.config import load_rig_config

        self.rig_config = load_rig_config(Path(config.rig_config))

    @property
    def _name(self) -> str:
        return self.config.rig_name

    def _open(self) -> None:
        cfg = self.rig_config
        parts = simulated_parts(cfg, haptics=False)  # the robot reads no Touch: the teleoperator does
        if parts is not None:
            self.simulator = parts.simulator.start()
        if parts is not None and parts.manipulators is not None:
            self.manipulators = parts.manipulators
        else:
            from magvla_data.rig.sensapex_uMp import open_manipulators

            self.manipulators = open_manipulators(cfg)
        if parts is not None and parts.camera is not None:
            self.camera = parts.camera
        else:
            from magvla_data.rig.opencv_camera import OpenCVCamera

            self.camera = OpenCVCamera(cfg.camera)
