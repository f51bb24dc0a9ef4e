"""A fixed-rate loop clock that never bursts.

    tick k at start + k * period ──► late by a period or more (a stall)? start again from now, missed ticks dropped

A loop that fell behind must not race through the ticks it missed: the control loop would send the manipulators
its missed commands back to back, each step within the speed limit for one period but the targets together
advancing faster than the limit (the uMp's own speed setting still bounds the motion), and the recorded command
stream would show a rate the loop never had. ``FixedRate.wait`` sleeps until the
next tick, and after a stall resumes at the nominal rate from the present.

A loop paced by its caller (LeRobot's record loop calling a plugin, a simulated rig stepped to the wall clock)
measures its step instead: ``caller_dt_s`` is the time since the previous call, bounded so that a stalled caller
never makes one step cover a long gap (the speed limits apply per step).

A loop's master clock is a ``now_ns`` and a ``sleep``: the wall's (``WallClock``: ``time.monotonic_ns``,
``time.sleep``), or, on a rig whose every part is the simulator's, a ``SimulatedClock`` whose ``sleep`` moves simulated
time on at once and steps what follows it (the simulator, its camera): the same loop then runs as fast as the CPU
goes, deterministically, with no thread. A ``SteppedClock`` steps them the same way on the wall's time (a simulated
rig paced to the wall, in one thread).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from magvla_data.errors import BadInput


class WallClock:
    """The master clock of a real rig: ``time.monotonic_ns`` (``CLOCK_MONOTONIC``, which the drivers stamp with)."""

    stepped = False
    simulated = False

    @staticmethod
    def now_ns() -> int:
        return time.monotonic_ns()

    @staticmethod
    def sleep(seconds: float) -> None:
        time.sleep(seconds)


class SteppedClock:
    """A master clock whose waits step what follows it (``follow``: the simulator, then its camera, in one thread):
    the wall's time (``now_ns``, ``sleep``; injectable) for a simulated rig paced to the wall."""

    stepped = True
    simulated = False

    def __init__(
        self, now_ns: Callable[[], int] = time.monotonic_ns, sleep: Callable[[float], None] = time.sleep
    ) -> None:
        self._now, self._sleep = now_ns, sleep
        self._followers: list[Callable[[], None]] = []

    def now_ns(self) -> int:
        return self._now()

    def sleep(self, seconds: float) -> None:
        self._sleep(seconds)
        for follower in self._followers:
            follower()

    def follow(self, follower: Callable[[], None]) -> None:
        """Call ``follower`` after every wait (in the order they were added)."""
        self._followers.append(follower)


class SimulatedClock(SteppedClock):
    """Simulated time: ``sleep`` advances it at once by the time asked (rounded to the ns), then steps the
    followers. A loop on it runs as fast as the CPU goes and the same on every run."""

    simulated = True

    def __init__(self, start_ns: int = 0) -> None:
        self._now_ns = int(start_ns)
        super().__init__(self._read, self._advance)

    def _read(self) -> int:
        return self._now_ns

    def _advance(self, seconds: float) -> None:
        self._now_ns += max(0, round(seconds * 1e9))


class FixedRate:
    """Ticks every ``period_ns`` on ``clock`` (ns), sleeping with ``sleep`` (s); both injectable for tests."""

    def __init__(
        self,
        period_ns: int,
        clock: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if period_ns <= 0:
            raise BadInput(f"period must be positive, got {period_ns} ns")
        self.period_ns, self._clock, self._sleep = int(period_ns), clock, sleep
        self._next_ns = clock()
        self.dropped = 0  # ticks skipped after stalls

    def wait(self) -> None:
        """Return at the next tick: sleep until it; when a period or more late (the work ran long, or the sleep
        overslept: a starved process wakes late), drop the missed ticks and count them now, at this tick."""
        now = self._clock()
        if now < self._next_ns:
            self._sleep((self._next_ns - now) / 1e9)
            now = self._clock()
        if now - self._next_ns >= self.period_ns:
            self.dropped += (now - self._next_ns) // self.period_ns
            self._next_ns = now
        self._next_ns += self.period_ns


MIN_CALLER_DT_S = 1e-3
MAX_CALLER_DT_S = 0.1


def caller_dt_s(now_s: float, last_s: float | None, first_s: float) -> float:
    """The step a caller-paced loop takes now: ``first_s`` on the first call, else the time since ``last_s``
    within ``MIN_CALLER_DT_S`` .. ``MAX_CALLER_DT_S`` (a stalled caller does not make one step cover the stall)."""
    if last_s is None:
        return first_s
    return min(max(now_s - last_s, MIN_CALLER_DT_S), MAX_CALLER_DT_S)
