"""The fixed-rate loop clock: nominal ticks, and no burst after a stall (on an injected clock, no sleeping)."""

import pytest

from magvla_data.pacing import FixedRate


class FakeClock:
    def __init__(self) -> None:
        self.now_ns = 1_000_000_000
        self.sleeps: list[float] = []
        self.oversleep_ns: list[int] = []  # how late each coming sleep wakes (a starved process), then on time

    def __call__(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now_ns += round(seconds * 1e9) + (self.oversleep_ns.pop(0) if self.oversleep_ns else 0)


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


def test_an_oversleep_is_counted_at_the_tick_it_delays() -> None:
    """A loop that records its ticks (the hardware recorder: commands sent + dropped) must learn of a late wake-up
    at that tick, not one tick later, where the tick may already belong to the next episode."""
    clock = FakeClock()
    rate = FixedRate(PERIOD_NS, clock, clock.sleep)
    _ticks(clock, rate, 5)
    clock.oversleep_ns = [100_000_000]  # the next sleep wakes 0.1 s late
    rate.wait()
    assert rate.dropped == 12  # 0.1 s at 120 Hz, known now
    tick = clock.now_ns
    assert _ticks(clock, rate, 3) == [tick + k * PERIOD_NS for k in (1, 2, 3)]  # then the nominal rate
    assert rate.dropped == 12


def test_a_period_must_be_positive() -> None:
    with pytest.raises(ValueError, match="period must be positive"):
        FixedRate(0)


def test_a_caller_paced_step_is_the_time_since_the_last_call_within_bounds() -> None:
    from magvla_data.pacing import MAX_CALLER_DT_S, MIN_CALLER_DT_S, caller_dt_s

    assert caller_dt_s(5.0, None, first_s=1 / 30) == 1 / 30  # the first call: the nominal step
    assert caller_dt_s(5.0, 4.96, first_s=1 / 30) == pytest.approx(0.04)
    assert caller_dt_s(5.0, 2.0, first_s=1 / 30) == MAX_CALLER_DT_S  # a stalled caller: one bounded step
    assert caller_dt_s(5.0, 5.0, first_s=1 / 30) == MIN_CALLER_DT_S  # two calls at once: never a zero step


def test_a_simulated_clock_moves_on_when_a_loop_sleeps_and_steps_its_followers_in_order() -> None:
    from magvla_data.pacing import SimulatedClock

    clock, seen = SimulatedClock(start_ns=5), []
    clock.follow(lambda: seen.append(("sim", clock.now_ns())))
    clock.follow(lambda: seen.append(("camera", clock.now_ns())))
    rate = FixedRate(PERIOD_NS, clock.now_ns, clock.sleep)
    for _ in range(3):
        rate.wait()
    assert clock.now_ns() == 5 + 2 * PERIOD_NS and rate.dropped == 0  # the first tick is now, no sleep
    assert seen == [("sim", 5 + PERIOD_NS), ("camera", 5 + PERIOD_NS), ("sim", 5 + 2 * PERIOD_NS),
                    ("camera", 5 + 2 * PERIOD_NS)]  # fmt: skip
    clock.sleep(-1.0)  # never backwards
    assert clock.now_ns() == 5 + 2 * PERIOD_NS
