"""One closed-loop control loop for every rig: the simulated one (``rollout.py``) and the lab rig (``hw_rollout.py``).

    every control step k (10 Hz):  clock.run_until(k dt)          time passes: physics steps, or the wall clock
                                                                  with the operator's teleop ticks in between
      rig.observe() ──► frame (H, W, 3) RGB, state (4,) ticks ──► PolicyController.observe
      inference idle and the executor wants one? ──► PolicyController.infer ──► chunk (K, 4) ticks
          arrives at k dt + clock.latency_s (0: at once) ──► executor.add
      executor.action(k) ──► SafetyLimits ──► each arm the gate lets the policy drive ──► move_absolute
    a chunk that arrives between two steps takes effect at once (the arms get step k-1's new action)

The parts are passed in: the clock (``SimulatedTime`` with its ``latency_ms``, or ``WallTime``), the executor
(``runtime.ChunkExecutor``: ensemble, newest or chunk, on either rig), the limits, the rig (``observe`` and the
manipulators) and the gate (which arms are the policy's now: a dead-man key, a clutch takeover). The policy only
observes and infers (``PolicyController``); everything else a rollout measures it reads in ``on_step``.

Stopping: ``on_step`` returns a reason to end the run (the task done, a takeover); the clock returns False when
its time is up (``max_duration_s``, or the simulator's own end); ``StopMotion`` raised by a tick (an emergency
stop) and ``DeviceLostError`` stop every arm at once. On every exit the arms the policy drove are stopped.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from magvla_data.pacing import FixedRate
from magvla_data.rig.interfaces import DeviceLostError
from magvla_data.rig.limits import SafetyLimits, arm_state_ticks, command_limited
from magvla_model.runtime import ChunkExecutor, PolicyController


class StopMotion(Exception):
    """Raised by a clock's tick to end the run at once with every arm stopped (an emergency stop)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class Clock(Protocol):
    """When the control loop runs."""

    latency_s: float  # an inference's result takes effect this long after its observation (0: at once)

    def run_until(self, t_s: float) -> bool:
        """Let time pass until ``t_s`` since the start; False when the run's time is up first."""
        ...


class ControlRig(Protocol):
    """What the loop reads and drives."""

    @property
    def manipulators(self) -> Sequence[Any]: ...

    @property
    def um_per_tick(self) -> float: ...

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        """This step's frame (H, W, 3) RGB and arm state (4,) ticks."""
        ...


class Gate(Protocol):
    """Which arms the policy may drive now."""

    def policy_arms(self) -> list[int]:
        """The arms that are the policy's (not the operator's)."""
        ...

    def active(self) -> bool:
        """Whether the policy may move them now (the dead-man key)."""
        ...


class AlwaysOn:
    """Both arms are the policy's, always (the simulated rig)."""

    def policy_arms(self) -> list[int]:
        return [0, 1]

    def active(self) -> bool:
        return True


@dataclass
class ControlStep:
    """What one control step saw and did (``on_step``)."""

    k: int
    state_ticks: np.ndarray  # (4,)
    frame_rgb: np.ndarray
    targets_ticks: np.ndarray | None  # (n, 2) for ``arms``; None: nothing commanded (held)
    arms: list[int]
    clipped: bool  # the limits changed the executor's action


@dataclass
class LoopResult:
    steps: int = 0
    commanded_steps: int = 0
    clipped_steps: int = 0
    ended_by: str = "time"  # "time", a reason ``on_step`` returned, a ``StopMotion`` reason, or "device_lost"
    reason: str = ""
    inference_ms: list[float] = field(default_factory=list)


class SimulatedTime:
    """The simulator's clock: time passes as physics steps (``rig.step``), each followed by ``after_step``.

    Args:
        rig: The ``SimRig``.
        latency_ms: Simulated inference latency, ms (rounded to physics steps).
        done: Whether the run is over (checked after every physics step: time up, the task held in the goal).
        after_step: Called after every physics step (a recording's streams).
    """

    def __init__(
        self, rig: Any, latency_ms: float, done: Callable[[], bool], after_step: Callable[[], None] | None = None
    ) -> None:
        self.rig, self.done, self.after_step = rig, done, after_step
        self.physics_hz = rig.world.config.physics_hz
        self.latency_s = round(latency_ms / 1000 * self.physics_hz) / self.physics_hz

    def run_until(self, t_s: float) -> bool:
        target = round(t_s * self.physics_hz)
        while self.rig.steps < target:
            self.rig.step()
            if self.after_step is not None:
                self.after_step()
            if self.done():
                return False
        return True


class WallTime:
    """The wall clock, in ticks of ``1 / (control_hz * substeps)``; each tick calls ``on_tick(dt_s)`` (the
    operator's teleop tick, the keys). A stall drops the missed ticks, never bursts them (``FixedRate``).

    Args:
        control_hz: The policy's rate, Hz.
        max_duration_s: The run's time is up after this long, s.
        substeps: Ticks per control step.
        on_tick: Called at every tick with its period, s; may raise ``StopMotion``.
        clock_ns: The master clock; ``sleep``: the sleep (both injectable).
    """

    latency_s = 0.0  # the inference takes the time it takes; its chunk is used as soon as it returns

    def __init__(
        self,
        control_hz: float,
        max_duration_s: float,
        substeps: int = 1,
        on_tick: Callable[[float], None] | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.tick_s = 1.0 / (control_hz * substeps)
        self.max_duration_s, self.on_tick, self.clock_ns = max_duration_s, on_tick, clock_ns
        self.rate = FixedRate(round(1e9 * self.tick_s), clock=clock_ns, sleep=sleep)
        self.start_ns = clock_ns()
        self.ticks = 0  # ticks run so far; tick i stands for time i * tick_s

    def run_until(self, t_s: float) -> bool:
        while self.ticks * self.tick_s <= t_s + 1e-9:
            self.rate.wait()
            if self.clock_ns() - self.start_ns >= self.max_duration_s * 1e9:
                return False
            if self.on_tick is not None:
                self.on_tick(self.tick_s)
            self.ticks += 1
        return True


class ControlLoop:
    """The policy's loop on a rig (module docstring).

    Args:
        controller: Observes and infers.
        executor: Turns the chunks into each step's action.
        limits: Every action passes them.
        rig: ``observe`` and the manipulators.
        clock: ``SimulatedTime`` or ``WallTime``.
        control_hz: Steps per second (the dataset's 10 Hz).
        gate: Which arms are the policy's now (``AlwaysOn``: both, always).
        on_command: Called with (state (4,), targets (n, 2), arms) after each command sent (a recording).
        on_step: Called after every step; returns a reason to end the run, or None.
    """

    def __init__(
        self,
        controller: PolicyController,
        executor: ChunkExecutor,
        limits: SafetyLimits,
        rig: ControlRig,
        clock: Clock,
        control_hz: float = 10.0,
        gate: Gate | None = None,
        on_command: Callable[[np.ndarray, np.ndarray, list[int]], None] | None = None,
        on_step: Callable[[ControlStep], str | None] | None = None,
    ) -> None:
        self.controller, self.executor, self.limits, self.rig, self.clock = controller, executor, limits, rig, clock
        self.dt = 1.0 / control_hz
        self.gate = gate if gate is not None else AlwaysOn()
        self.on_command, self.on_step = on_command, on_step
        self.latency_steps = math.ceil(clock.latency_s / self.dt - 1e-9)  # control steps an inference spans
        self.result = LoopResult()
        self._holding = False

    def _state(self) -> np.ndarray:
        return arm_state_ticks(self.rig.manipulators)  # (4,)

    def _command(self, k: int, state: np.ndarray) -> tuple[np.ndarray | None, list[int], bool]:
        """The executor's action for step k to the policy's arms (none: they hold); (targets, arms, clipped)."""
        arms = self.gate.policy_arms()
        action = self.executor.action(k)
        if not arms or not self.gate.active() or action is None:
            if self._holding and not self.gate.active():  # the dead-man key was released: stop them now
                for i in arms:
                    self.rig.manipulators[i].stop()
                self._holding = False
            return None, arms, False
        targets, clipped = command_limited(
            self.rig.manipulators, state, action, self.limits, self.dt, self.rig.um_per_tick, arms
        )
        if self.on_command is not None:
            self.on_command(state, targets, arms)
        self._holding = True
        return targets, arms, clipped

    def run(self) -> LoopResult:
        """Step until the clock's time is up or ``on_step`` ends the run; every arm stopped on the way out."""
        result = self.result
        try:
            self._run()
        except StopMotion as stop:
            result.ended_by = stop.reason
        except DeviceLostError as exc:
            result.ended_by, result.reason = "device_lost", str(exc)
        finally:
            for m in self.rig.manipulators:  # stop what can still be stopped
                with contextlib.suppress(Exception):
                    m.stop()
        return result

    def _run(self) -> None:
        result, executor, controller = self.result, self.executor, self.controller
        pending: tuple[float, int, np.ndarray] | None = None  # (arrives at s, t_r, chunk)
        k = 0
        while True:
            t_s = k * self.dt
            if pending is not None and pending[0] < t_s - 1e-9:  # arrives between two steps: effective at once
                if not self.clock.run_until(pending[0]):
                    return
                executor.add(pending[1], pending[2])
                pending = None
                self._command(k - 1, self._state())
            if not self.clock.run_until(t_s):
                return
            if pending is not None and pending[0] <= t_s + 1e-9:
                executor.add(pending[1], pending[2])
                pending = None
            frame, state = self.rig.observe()
            controller.observe(frame, state)
            if pending is None and executor.wants_inference(k, self.latency_steps):
                started = time.perf_counter()
                chunk = controller.infer()
                result.inference_ms.append(1000 * (time.perf_counter() - started))
                if self.clock.latency_s == 0:
                    executor.add(k, chunk)
                else:
                    pending = (t_s + self.clock.latency_s, k, chunk)
            targets, arms, clipped = self._command(k, state)
            result.steps += 1
            result.commanded_steps += targets is not None
            result.clipped_steps += clipped
            if self.on_step is not None:
                reason = self.on_step(ControlStep(k, state, frame, targets, arms, clipped))
                if reason is not None:
                    result.ended_by = reason
                    return
            k += 1
