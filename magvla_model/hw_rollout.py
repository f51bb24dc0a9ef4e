"""Closed-loop control on the lab rig: the same 10 Hz loop as the simulated rollout, behind a dead-man key.

    camera frame + both uMp positions ──► PolicyController (history, cache, ensembling) ──► SafetyLimits
      ──► move_absolute per arm, only while the dead-man key is held

Dead man: the operator holds SPACE (the terminal repeats it ~30 times/s while held); when no SPACE has arrived for
``deadman_timeout_s`` both manipulators are stopped and the policy keeps observing but commands nothing.
Emergency stop: ``q`` or ESC stops both manipulators at once and ends the run. A lost device (``DeviceLostError``)
stops everything too. The manipulator drivers apply their own workspace and speed clamps on top (``rig.yaml``).
Corrections (``--corrections RAW2``, ``hw_corrections.ClutchHandover``): pressing a Touch clutch hands that arm to
the operator at once, whether or not the dead-man key is held; releasing it hands the arm back to the policy.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from magvla_data.pacing import FixedRate
from magvla_data.rig.interfaces import Camera, DeviceLostError, KeySource, Manipulator
from magvla_model.hw_corrections import ClutchHandover
from magvla_model.runtime import PolicyController, SafetyLimits, command_arms

DEADMAN_KEY = " "
STOP_KEYS = ("q", "\x1b")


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
    handover: ClutchHandover | None = None,
) -> HardwareRunResult:
    """The policy's loop at ``control_hz`` (``FixedRate``: a stall drops ticks, never bursts them).

    With ``handover`` the loop runs ``handover.substeps`` times faster: every tick the Touch clutches are read and
    an arm whose clutch is down follows its operator's hand (the policy's commands for it stop at once); the
    policy observes and commands the other arm every ``substeps``-th tick, from the camera's newest frame.
    """
    substeps = handover.substeps if handover is not None else 1
    dt = 1.0 / control_hz
    rate = FixedRate(round(1e9 * dt / substeps), clock=lambda: round(clock() * 1e9), sleep=sleep)
    start = clock()
    last_deadman = -np.inf
    steps = commanded = 0
    holding = False
    k = -1
    try:
        while True:
            rate.wait()
            tick = clock()
            if tick - start >= max_duration_s:
                break
            k += 1
            while (key := keys.poll()) is not None:
                if key in STOP_KEYS:
                    for m in manipulators:
                        m.stop()
                    return HardwareRunResult(steps, commanded, "emergency_stop")
                if key == DEADMAN_KEY:
                    last_deadman = tick
            held = handover.tick(dt / substeps) if handover is not None else (False, False)
            if k % substeps:
                continue
            frame = handover.latest_frame() if handover is not None else camera.read()
            state = np.concatenate([m.read().position_ticks[:2] for m in manipulators])
            action = controller.step(frame.image, state)
            steps += 1
            policy_arms = [i for i in range(len(manipulators)) if not held[i]]
            if tick - last_deadman <= deadman_timeout_s and policy_arms:
                targets = limits.limit(state, action, dt)
                command_arms([manipulators[i] for i in policy_arms], state.reshape(-1, 2)[policy_arms].reshape(-1),
                             targets[policy_arms], dt, um_per_tick)  # fmt: skip
                if handover is not None:
                    handover.commanded(state, targets, policy_arms)
                commanded += 1
                holding = True
            elif holding:  # the key was released: stop the policy's arms now
                for i in policy_arms:
                    manipulators[i].stop()
                holding = False
    except DeviceLostError as exc:
        for m in manipulators:  # stop what can still be stopped
            with contextlib.suppress(Exception):
                m.stop()
        return HardwareRunResult(steps, commanded, "device_lost", str(exc))
    for m in manipulators:
        m.stop()
    return HardwareRunResult(steps, commanded, "time")
