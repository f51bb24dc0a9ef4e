"""Closed-loop control on the lab rig: the same 10 Hz loop as the simulated rollout, behind a dead-man key.

    camera frame + both uMp positions ──► PolicyController (history, cache, ensembling) ──► SafetyLimits
      ──► move_absolute per arm, only while the dead-man key is held

Dead man: the operator holds SPACE (the terminal repeats it ~30 times/s while held); when no SPACE has arrived for
``deadman_timeout_s`` both manipulators are stopped and the policy keeps observing but commands nothing.
Emergency stop: ``q`` or ESC stops both manipulators at once and ends the run. A lost device (``DeviceLostError``)
stops everything too. The manipulator drivers apply their own workspace and speed clamps on top (``rig.yaml``).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from magvla_data.rig.interfaces import Camera, DeviceLostError, Manipulator
from magvla_model.runtime import PolicyController, SafetyLimits, command_arms

DEADMAN_KEY = " "
STOP_KEYS = ("q", "\x1b")


class KeySource(Protocol):
    def poll(self) -> str | None: ...


@dataclass
class HardwareRunResult:
    steps: int
    commanded_steps: int
    ended_by: str  # "emergency_stop", "time", "device_lost"
    reason: str = ""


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
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> HardwareRunResult:
    dt = 1.0 / control_hz
    start = clock()
    last_deadman = -np.inf
    steps = commanded = 0
    holding = False
    try:
        while clock() - start < max_duration_s:
            tick = clock()
            while (key := keys.poll()) is not None:
                if key in STOP_KEYS:
                    for m in manipulators:
                        m.stop()
                    return HardwareRunResult(steps, commanded, "emergency_stop")
                if key == DEADMAN_KEY:
                    last_deadman = tick
            frame = camera.read()
            state = np.concatenate([m.read().position_ticks[:2] for m in manipulators])
            action = controller.step(frame.image, state)
            steps += 1
            if tick - last_deadman <= deadman_timeout_s:
                targets = limits.limit(state, action, dt)
                command_arms(manipulators, state, targets, dt, um_per_tick)
                commanded += 1
                holding = True
            elif holding:  # the key was released: stop now
                for m in manipulators:
                    m.stop()
                holding = False
            sleep(max(0.0, dt - (clock() - tick)))
    except DeviceLostError as exc:
        for m in manipulators:  # stop what can still be stopped
            with contextlib.suppress(Exception):
                m.stop()
        return HardwareRunResult(steps, commanded, "device_lost", str(exc))
    for m in manipulators:
        m.stop()
    return HardwareRunResult(steps, commanded, "time")


def open_rig(config: Any) -> tuple[list[Any], Any]:
    """The two manipulators and the camera of a rig config (real drivers)."""
    from magvla_data.rig.opencv_camera import OpenCVCamera
    from magvla_data.rig.sensapex_uMp import SensapexManipulator, open_ump

    ump = open_ump(config.sensapex_address, config.sensapex_group)
    arms = [
        SensapexManipulator(f"{arm}_manipulator", ump, config.manipulators[i], config.um_per_tick)
        for i, arm in enumerate(("left", "right"))
    ]
    return arms, OpenCVCamera(config.camera)
