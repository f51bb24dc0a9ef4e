"""The fixed-rate loop clock: nominal ticks, and no burst after a stall (on an injected clock, no sleeping)."""

import pytest

from magvla_data.pacing import FixedRate


class FakeClock:
    def __init__(self) -> None:
        self.now_ns = 1_000_000_000
        self.sleeps: list[float] = []

    def __call__(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now_ns += round(seconds * 1e9)


PERIOD_NS = 8_333_333  # 120 Hz


def _ticks(clock: FakeClock, rate: FixedRate, n: int, work_ns: int = 1_000_000) -> list[int]:
    out = []
    for _ in range(n):
        rate.wait()
        out.append(clock.now_ns)
        clock.now_ns += work_ns
    return out


def test_ticks_keep_the_nominal_period_without_drift() -> None:
    clock = FakeClock()
    rate = FixedRate(PERIOD_NS, clock, clock.sleep)
    ticks = _ticks(clock, rate, 120)
    assert ticks[-1] - ticks[0] == 119 * PERIOD_NS  # no drift from the work inside the loop
    assert rate.dropped == 0


def test_after_a_stall_the_missed_ticks_are_dropped_not_sent_back_to_back() -> None:
    clock = FakeClock()
    rate = FixedRate(PERIOD_NS, clock, clock.sleep)
    before = _ticks(clock, rate, 10)
    clock.now_ns += 300_000_000  # a 0.3 s stall (a starved thread, a slow device call)
    after = _ticks(clock, rate, 10)
    gaps = [b - a for a, b in zip(after, after[1:], strict=False)]
    assert all(g == PERIOD_NS for g in gaps)  # the nominal rate at once: no catch-up burst
    assert after[0] - before[-1] >= 300_000_000
    assert rate.dropped == 35  # 0.3 s at 120 Hz, less the tick that was due


def test_a_slightly_late_tick_keeps_the_schedule() -> None:
    clock = FakeClock()
    rate = FixedRate(PERIOD_NS, clock, clock.sleep)
    ticks = _ticks(clock, rate, 3)
    clock.now_ns += PERIOD_NS  # with the 1 ms of work, late by 1 ms: that tick comes at once, the next on the grid
    ticks += _ticks(clock, rate, 3)
    assert ticks[-1] - ticks[0] == 5 * PERIOD_NS and rate.dropped == 0


def test_a_period_must_be_positive() -> None:
    with pytest.raises(ValueError, match="period must be positive"):
        FixedRate(0)
