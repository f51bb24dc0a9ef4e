"""The two robots: thin over ``magvla_data.sim.live`` (simulated) and magvla's rig drivers (hardware)."""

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
from magvla_data.rig.limits import arm_state_ticks
from magvla_data.rig.teleop import move_arms
from magvla_data.scheduling import RealtimeWatch
from magvla_data.sim.live import LiveSim, LiveSimConfig, register, unregister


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


class MagvlaSim(live_rigs.Precalibrated, Robot):
    """The simulated rig (``--robot.type=magvla_sim``)."""

    config_class = MagvlaSimConfig
    name = "magvla_sim"

    def __init__(self, config: MagvlaSimConfig) -> None:
        super().__init__(config)
        self.config = config
        self.sim: LiveSim | None = None
        # benchmarks/lerobot_record.py and the dagger test: every observation's capture time (ns, monotonic) and the
        # arms' state (ticks), one observation a line
        trace = os.environ.get("MAGVLA_OBSERVATION_TRACE")
        self._trace = open(trace, "a", buffering=1) if trace else None  # noqa: SIM115 - closed in disconnect
        self._scheduling: RealtimeWatch  # made at connect(): it leaves the threads real-time by then as they are

    @cached_property
    def _features(self) -> tuple[dict[str, Any], dict[str, Any]]:
        from magvla_data.sim.render import RenderConfig

        render = RenderConfig()
        return _features(render.height_px, render.width_px, self.config.action)

    @property
    def cameras(self) -> dict[str, Any]:
        """The microscope (LeRobot sizes its image writers by the number of cameras)."""
        return {"microscope": self.sim.rig.camera if self.sim is not None else None}

    @property
    def observation_features(self) -> dict[str, Any]:
        return self._features[0]

    @property
    def action_features(self) -> dict[str, Any]:
        return self._features[1]

    @property
    def is_connected(self) -> bool:
        return self.sim is not None

    def connect(self, calibrate: bool = True) -> None:
        if self.sim is not None:
            raise RuntimeError(f"{self} is already connected")
        self.sim = LiveSim(LiveSimConfig(task=self.config.task, seed=self.config.seed, hold_s=self.config.hold_s))
        register(self.config.sim_name, self.sim)
        self._scheduling = RealtimeWatch()  # LeRobot's encoders, opened after this, as root: magvla_data.scheduling

    def get_observation(self) -> dict[str, Any]:
        if self.sim is None:
            raise RuntimeError(f"{self} is not connected")
        self._scheduling.check()
        state, frame = self.sim.observe()
        if self._trace is not None:
            self._trace.write(" ".join([str(time.monotonic_ns()), *(f"{v:.1f}" for v in state)]) + "\n")
        return {**{n: float(v) for n, v in zip(ROBOT_STATE_NAMES, state, strict=True)}, "microscope": frame}

    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        if self.sim is None:
            raise RuntimeError(f"{self} is not connected")
        sim = self.sim
        state = sim.state_ticks()
        applied = sim.apply(_action_delta(action, self.config.action, state))
        return robot_action(self.config.action, state, applied)  # what was commanded, in the robot's kind

    def disconnect(self) -> None:
        if self.sim is not None:
            unregister(self.config.sim_name, self.sim)
            self.sim = None
        if self._trace is not None:
            self._trace.close()
            self._trace = None


class MagvlaRig(live_rigs.Precalibrated, Robot):
    """The lab rig (``--robot.type=magvla_rig``): both uMp and the microscope camera, from a magvla rig config.

    Every action passes the rig's workspace and speed limits (each arm's mapping in the rig config); a lost
    device stops both arms and raises.
    """

    config_class = MagvlaRigConfig
    name = "magvla_rig"

    def __init__(self, config: MagvlaRigConfig) -> None:
        super().__init__(config)
        self.config = config
        from magvla_data.rig.config import load_rig_config

        self.rig_config = load_rig_config(Path(config.rig_config))
        self.manipulators: tuple[Any, ...] = ()
        self.camera: Any = None
        self._last_action: float | None = None
        self._scheduling: RealtimeWatch  # made at connect(): it leaves the threads real-time by then as they are

    @property
    def cameras(self) -> dict[str, Any]:
        """The microscope (LeRobot sizes its image writers by the number of cameras)."""
        return {"microscope": self.camera}

    @property
    def observation_features(self) -> dict[str, Any]:
        return _features(self.rig_config.camera.height, self.rig_config.camera.width, self.config.action)[0]

    @property
    def action_features(self) -> dict[str, Any]:
        return _features(self.rig_config.camera.height, self.rig_config.camera.width, self.config.action)[1]

    @property
    def is_connected(self) -> bool:
        return bool(self.manipulators) and self.camera is not None

    def connect(self, calibrate: bool = True) -> None:
        from magvla_data.rig.opencv_camera import OpenCVCamera
        from magvla_data.rig.sensapex_uMp import open_manipulators

        cfg = self.rig_config
        opened: list[Any] = []
        try:
            self.manipulators = open_manipulators(cfg)
            opened.extend(self.manipulators)
            self.camera = OpenCVCamera(cfg.camera)
        except BaseException:
            for device in opened:
                with contextlib.suppress(Exception):
                    device.close()
            self.manipulators = ()
            raise
        live_rigs.register(self.config.rig_name, self.manipulators)
        self._scheduling = RealtimeWatch()  # LeRobot's encoders, opened after this, as root: magvla_data.scheduling

    def get_observation(self) -> dict[str, Any]:
        if not self.is_connected:
            raise RuntimeError(f"{self} is not connected")
        self._scheduling.check()
        state = arm_state_ticks(self.manipulators)
        frame = self.camera.read()
        return {**{n: float(v) for n, v in zip(ROBOT_STATE_NAMES, state, strict=True)}, "microscope": frame.image}

    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        if not self.is_connected:
            raise RuntimeError(f"{self} is not connected")
        now = time.monotonic()
        dt = caller_dt_s(now, self._last_action, first_s=1 / self.rig_config.camera.fps)
        self._last_action = now
        from magvla_data.rig.interfaces import DeviceLostError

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

    def disconnect(self) -> None:
        live_rigs.unregister(self.config.rig_name)
        for m in self.manipulators:
            with contextlib.suppress(Exception):
                m.stop()
        for device in (self.camera, *self.manipulators):
            if device is not None:
                with contextlib.suppress(Exception):
                    device.close()
        self.manipulators, self.camera = (), None
