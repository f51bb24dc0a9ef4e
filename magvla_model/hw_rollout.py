"""Closed-loop control on the lab rig: ``control.ControlLoop`` on the wall clock, behind a dead-man key.

    WallTime ticks (10 Hz, or 100 Hz with corrections): keys ──► dead man / emergency stop; the clutches
      ──► ControlLoop every 10 Hz: the camera's newest frame + both uMp positions ──► PolicyController
      ──► ChunkExecutor (ensemble / newest / chunk) ──► SafetyLimits ──► the policy's arms, while the key is held

Dead man: the operator holds SPACE (the terminal repeats it ~30 times/s while held); when no SPACE has arrived for
``deadman_timeout_s`` the policy's arms are stopped and the policy keeps observing but commands nothing.
Emergency stop: ``q`` or ESC stops both manipulators at once and ends the run. A lost device (``DeviceLostError``)
stops everything too. The manipulator drivers apply their own workspace and speed clamps on top (``rig.yaml``).
Corrections (``--corrections RAW2``, ``magvla_data/record/clutch.py``): pressing a Touch clutch hands that arm to
the operator at once, whether or not the dead-man key is held; releasing it hands the arm back to the policy.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from magvla_data.record.clutch import ClutchHandover
from magvla_data.rig.camera_thread import CameraThread
from magvla_data.rig.interfaces import Camera, KeySource, Manipulator
from magvla_data.rig.limits import SafetyLimits, arm_state_ticks
from magvla_model.control import ControlLoop, StopMotion, WallTime
from magvla_model.rollout_config import Execution
from magvla_model.runtime import ChunkExecutor, PolicyController

DEADMAN_KEY = " "
STOP_KEYS = ("q", "\x1b")


@dataclass
class HardwareRunResult:
    steps: int
    commanded_steps: int
    ended_by: str  # "emergency_stop", "time", "device_lost"
    reason: str = ""
    inferences: int = 0


class _Operator:
    """The operator's side of the loop at every tick: the keys, and the clutches (with corrections)."""

    def __init__(
        self,
        keys: KeySource,
        handover: ClutchHandover | None,
        deadman_timeout_s: float,
        clock_ns: Callable[[], int],
    ) -> None:
        self.keys, self.handover, self.clock_ns = keys, handover, clock_ns
        self.deadman_ns = round(deadman_timeout_s * 1e9)
        self.last_deadman_ns: int | None = None
        self.held = (False, False)

    def tick(self, dt_s: float) -> None:
        while (key := self.keys.poll()) is not None:
            if key in STOP_KEYS:
                raise StopMotion("emergency_stop")
            if key == DEADMAN_KEY:
                self.last_deadman_ns = self.clock_ns()
        if self.handover is not None:
            self.held = self.handover.tick(dt_s)

    def policy_arms(self) -> list[int]:
        return [i for i in (0, 1) if not self.held[i]]

    def active(self) -> bool:
        return self.last_deadman_ns is not None and self.clock_ns() - self.last_deadman_ns <= self.deadman_ns


class _HardwareControlRig:
    def __init__(self, manipulators: Sequence[Manipulator], frames: Callable[[], np.ndarray], um_per_tick: float):
        self.manipulators, self.frames, self.um_per_tick = manipulators, frames, um_per_tick

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        frame = self.frames()
        return frame, arm_state_ticks(self.manipulators)


def control_loop(
    manipulators: Sequence[Manipulator],
    camera: Camera,
    controller: PolicyController,
    limits: SafetyLimits,
    keys: KeySource,
    max_duration_s: float,
    control_hz: float = 10.0,
    deadman_timeout_s: float = 0.25,
    um_per_tick: float = 1.0,
    execution: Execution = Execution.ensemble,
    decay: float = 0.01,
    clock_ns: Callable[[], int] = time.monotonic_ns,
    sleep: Callable[[float], None] = time.sleep,
    handover: ClutchHandover | None = None,
) -> HardwareRunResult:
    """The policy's loop on the rig (module docstring); the camera is read on its own thread (the handover's,
    which also records its frames, with corrections)."""
    substeps = handover.substeps if handover is not None else 1
    operator = _Operator(keys, handover, deadman_timeout_s, clock_ns)
    clock = WallTime(control_hz, max_duration_s, substeps, operator.tick, clock_ns, sleep)
    camera_thread = handover.camera if handover is not None else CameraThread(camera)

    def frames() -> np.ndarray:
        return camera_thread.latest().image

    loop = ControlLoop(
        controller,
        ChunkExecutor(execution, decay),
        limits,
        _HardwareControlRig(manipulators, frames, um_per_tick),
        clock,
        control_hz,
        gate=operator,
        on_command=handover.commanded if handover is not None else None,
    )
    if handover is not None:
        result = loop.run()
    else:
        with camera_thread:
            result = loop.run()
    return HardwareRunResult(
        result.steps, result.commanded_steps, result.ended_by, result.reason, len(result.inference_ms)
    )
