"""The two teleoperators: the scripted operator of the simulator (``magvla_data.rig.simulated.ScriptedHands``) and
magvla's Touch driver and mapping."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.teleoperators.teleoperator import Teleoperator

from lerobot_teleoperator_magvla.config_magvla import MagvlaScriptedConfig, MagvlaTouchConfig
from magvla_data.contract import ARMS, RobotAction, robot_action, robot_action_names
from magvla_data.errors import BadInput
from magvla_data.pacing import caller_dt_s
from magvla_data.rig import live_rigs
from magvla_data.rig.limits import arm_state_ticks
from magvla_data.rig.simulated import ScriptedHands

FEEDBACK_NAMES = tuple(f"force_{arm}_{axis}" for arm in ARMS for axis in "xyz")


class MagvlaScripted(live_rigs.Precalibrated, Teleoperator):
    """The scripted operator (``--teleop.type=magvla_scripted``) of the ``magvla_sim`` robot in this process."""

    config_class = MagvlaScriptedConfig
    name = "magvla_scripted"

    def __init__(self, config: MagvlaScriptedConfig) -> None:
        super().__init__(config)
        self.config = config
        self.hands: ScriptedHands | None = None
        self._connected = False

    @property
    def action_features(self) -> dict[str, type]:
        return {n: float for n in robot_action_names(self.config.action)}

    @property
    def feedback_features(self) -> dict[str, type]:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self, calibrate: bool = True) -> None:
        self._connected = True  # the simulated rig is found at the first action (the robot may connect later)

    def get_action(self) -> dict[str, float]:
        sim = live_rigs.simulator(self.config.sim_name)
        if sim is None:
            raise RuntimeError(
                f"magvla_scripted drives the magvla_sim robot named {self.config.sim_name!r} in this process; "
                "use it with --robot.type=magvla_sim"
            )
        if self.hands is None or self.hands.sim is not sim:
            self.hands = ScriptedHands(sim, self.config.style)
        move = self.hands.action()
        start = None
        if self.config.action == RobotAction.POSITION:  # a target: where the arms are + the move
            arms = live_rigs.lookup(self.config.sim_name)
            assert arms is not None  # registered with the simulator
            start = arm_state_ticks(arms)
        return robot_action(self.config.action, start, move)

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        """The scripted operator needs no feedback."""

    def disconnect(self) -> None:
        self.hands, self._connected = None, False


class MagvlaTouch(live_rigs.Precalibrated, Teleoperator):
    """Two Geomagic Touch devices (``--teleop.type=magvla_touch``) through magvla's mapping, clutch and limits."""

    config_class = MagvlaTouchConfig
    name = "magvla_touch"

    def __init__(self, config: MagvlaTouchConfig) -> None:
        super().__init__(config)
        self.config = config
        from magvla_data.rig.config import load_rig_config

        self.rig_config = load_rig_config(Path(config.rig_config))
        self.touch: Any = None
        self.mappings: tuple[Any, ...] = ()
        self.forces: tuple[Any, ...] = ()
        self._feedback = np.zeros((2, 3))
        self._last: float | None = None

    @property
    def action_features(self) -> dict[str, type]:
        return {n: float for n in robot_action_names(self.config.action)}

    @property
    def feedback_features(self) -> dict[str, type]:
        return {n: float for n in FEEDBACK_NAMES}

    @property
    def is_connected(self) -> bool:
        return self.touch is not None

    def connect(self, calibrate: bool = True) -> None:
        from magvla_data.force import TOUCH_CONTINUOUS_N, HapticForce
        from magvla_data.rig.teleop import ArmMapping
        from magvla_data.rig.touch import TouchPair

        cfg = self.rig_config
        feedback = any(h.force_feedback.active for h in cfg.haptics)
        self.touch = TouchPair(
            (cfg.haptics[0].name, cfg.haptics[1].name),
            stale_s=cfg.haptic_timeout_s,
            max_force_n=TOUCH_CONTINUOUS_N if feedback else None,
        )
        arms = live_rigs.lookup(self.config.rig_name)
        starts = []
        for i in range(2):
            if arms is not None:
                starts.append(np.asarray(arms[i].read().position_ticks[:2], dtype=float))
            else:  # no magvla_rig robot here: the middle of the workspace
                lo, hi = np.asarray(cfg.mapping[i].workspace_min_ticks), np.asarray(cfg.mapping[i].workspace_max_ticks)
                starts.append((lo + hi) / 2)
        self.mappings = tuple(ArmMapping.start(cfg.mapping[i], starts[i]) for i in range(2))
        self.forces = tuple(HapticForce(cfg.haptics[i].force_feedback) for i in range(2))

    def get_action(self) -> dict[str, float]:
        if self.touch is None:
            raise RuntimeError(f"{self} is not connected")
        now = time.monotonic()
        dt = caller_dt_s(now, self._last, first_s=1 / self.rig_config.camera.fps)
        self._last = now
        start = self._move_start_ticks() if self.config.action == RobotAction.POSITION else None  # a target: + move
        deltas = np.zeros((2, 2))
        for i, device in enumerate(self.touch.devices):
            sample = device.read()  # a lost Touch raises DeviceLostError: LeRobot's loop stops
            cmd = self.mappings[i].update(sample.position_mm, sample.buttons, dt)
            if cmd.engaged:
                deltas[i] = cmd.delta_ticks
            wall = self.mappings[i].wall_overshoot_mm(sample.position_mm) if cmd.engaged else np.zeros(3)
            force = self.forces[i].update(wall, sample.position_mm, cmd.engaged, now) + self._feedback[i]
            device.set_force(force)
        return robot_action(self.config.action, start, deltas.reshape(4))

    def _move_start_ticks(self) -> np.ndarray:
        """Where the hands' move starts (4,) ticks: the arms of the magvla_rig robot in this process (the policy may
        have moved them), else the mappings' own last commands."""
        arms = live_rigs.lookup(self.config.rig_name)
        return arm_state_ticks(arms) if arms is not None else np.concatenate([m.command_ticks for m in self.mappings])

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        """Extra force (N) per device, added to the workspace walls: ``force_{left,right}_{x,y,z}``."""
        values = np.array([float(feedback.get(n, 0.0)) for n in FEEDBACK_NAMES]).reshape(2, 3)
        if not np.isfinite(values).all():
            raise BadInput("magvla_touch feedback must be finite forces in newtons")
        self._feedback = values

    def disconnect(self) -> None:
        if self.touch is not None:
            for device in self.touch.devices:
                with contextlib.suppress(Exception):
                    device.set_force(np.zeros(3))
            with contextlib.suppress(Exception):
                self.touch.close()
        self.touch = None
