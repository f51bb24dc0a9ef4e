"""Keep the process's threads on ordinary scheduling around code that raises them to real-time priority.

SVT-AV1 (the AV1 encoder in PyAV's wheels, LeRobot's default codec and the build's) run as root, or with
CAP_SYS_NICE, puts the thread that opens an encoder under ``SCHED_FIFO`` at priority 99, and starts its ~40
worker threads there too. Compute-bound threads at that priority take every core from everything else the
machine runs (a recorder's camera and haptic threads, the operator's display): the kernel leaves ordinary tasks
5 % of the CPU (``sched_rt_runtime_us``). And the policy outlives the encode: the opening thread stays real-time,
and every process it starts afterwards (a browser, a LeRobot tool, a recorder) inherits ``SCHED_FIFO`` 99.

``ordinary_scheduling()`` notes each thread's policy on entry; ``restore()`` (call it after a call that may have
started the encoder) and the exit put every thread of the process that became real-time inside back to the
entering thread's policy. ``RealtimeWatch`` does the same from time to time, for encoders opened by code that is
not ours. Threads a device SDK starts inside ``device_threads()`` (the Touch's servo loop, which may run real-time
by design) are never put back. Linux only (elsewhere they do nothing); a thread that cannot be changed is left as
it is.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

REALTIME = {getattr(os, "SCHED_FIFO", -1), getattr(os, "SCHED_RR", -2)}
OTHER = getattr(os, "SCHED_OTHER", 0)
THREADS = Path("/proc/self/task")  # this process's threads, by id
_DEVICE_THREADS: set[int] = set()  # started by a device SDK (device_threads): their priority is the SDK's


def _policies() -> dict[int, int]:
    """Each thread of this process -> its scheduling policy (threads that end meanwhile are left out)."""
    out: dict[int, int] = {}
    try:
        tids = [int(name) for name in os.listdir(THREADS)]
    except OSError:
        return out
    for tid in tids:
        with suppress(OSError):
            out[tid] = os.sched_getscheduler(tid)
    return out


def realtime_threads() -> list[int]:
    """The thread ids of this process under a real-time policy (``SCHED_FIFO`` / ``SCHED_RR``)."""
    return sorted(tid for tid, policy in _policies().items() if policy in REALTIME)


def demote(tids: list[int], policy: int | None = None) -> int:
    """Put the threads ``tids`` of this process on ``policy`` (``SCHED_OTHER`` by default) at priority 0; how many
    were changed (an id that is not one of this process's threads is left alone: the call takes any on the
    machine)."""
    if policy is None:
        policy = OTHER
    changed = 0
    for tid in tids:
        if not (THREADS / str(tid)).is_dir():
            continue
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(0))
            changed += 1
        except OSError:  # ended meanwhile, or not ours to change
            pass
    return changed


class SchedulingGuard:
    """What ``ordinary_scheduling`` yields: ``restore()`` puts back the threads raised since it was made."""

    def __init__(self) -> None:
        self.enabled = hasattr(os, "sched_getscheduler") and THREADS.is_dir()
        self.before = _policies() if self.enabled else {}
        own = os.sched_getscheduler(0) if self.enabled else 0
        self.policy = OTHER if own in REALTIME else own

    def restore(self) -> int:
        """Put back every thread that became real-time since the guard was made; how many."""
        if not self.enabled:
            return 0
        policies = _policies()
        raised = [t for t, p in policies.items() if p in REALTIME and self.before.get(t) not in REALTIME]
        return demote([t for t in raised if t not in _DEVICE_THREADS], self.policy)


@contextmanager
def device_threads() -> Iterator[None]:
    """The threads started inside the block belong to a device SDK (a haptic servo loop): they keep the priority
    the SDK gives them, whatever guard or watch looks later."""
    before = set(_policies())
    try:
        yield
    finally:
        _DEVICE_THREADS.update(set(_policies()) - before)


@contextmanager
def ordinary_scheduling() -> Iterator[SchedulingGuard]:
    """Threads raised to a real-time policy inside the block are put back at ``restore()`` and at exit."""
    guard = SchedulingGuard()
    try:
        yield guard
    finally:
        guard.restore()


class RealtimeWatch:
    """For a long-running process whose other parts may open such an encoder (LeRobot's recorder, which encodes
    while magvla's robot records): ``check()`` puts back, at most once every ``every_s``, the threads that became
    real-time after the watch was made; those real-time before it (a haptic device's servo loop) keep their
    priority."""

    def __init__(self, every_s: float = 1.0, clock: Callable[[], float] | None = None) -> None:
        self.every_s, self.clock = every_s, clock or time.monotonic
        self.guard = SchedulingGuard()
        self._next_s = self.clock() + every_s

    def check(self) -> int:
        """How many threads were put back (0 until ``every_s`` has passed since the last look)."""
        now = self.clock()
        if now < self._next_s:
            return 0
        self._next_s = now + self.every_s
        return self.guard.restore()
