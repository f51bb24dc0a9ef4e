"""The simulated rig on an injected wall clock (sim/live.py): physics follows the clock, moves pass the limits."""

import numpy as np
import pytest

from magvla_data.sim import live
from magvla_data.sim.live import LiveSim, LiveSimConfig, ScriptedHands


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_the_physics_follows_the_clock_and_never_jumps() -> None:
    clock = Clock()
    sim = LiveSim(LiveSimConfig(task="A", seed=2, max_catch_up_s=0.25), clock)
    clock.t += 0.1
    state, frame = sim.observe()
    assert sim.rig.t_s == pytest.approx(0.1, abs=sim.rig.world.dt_s) and state.shape == (4,)
    assert frame.shape == (960, 1280, 3) and frame.dtype == np.uint8
    before = sim.rig.t_s
    clock.t += 5.0  # the caller stalled: at most max_catch_up_s more
    sim.observe()
    assert 0.25 - 2 * sim.rig.world.dt_s <= sim.rig.t_s - before <= 0.25 + 1e-9


def test_a_move_beyond_the_speed_limit_is_cut_to_it() -> None:
    clock = Clock()
    sim = LiveSim(LiveSimConfig(task="B", seed=1), clock)
    clock.t += 0.1
    applied = sim.apply(np.array([1e6, 0.0, np.nan, 0.0]), dt_s=0.1)
    limit = sim.rig.config.mapping[0].max_speed_ticks_s * 0.1
    assert 0 < applied[0] <= limit + 1e-6 and applied[2] == 0.0  # NaN counts as 0


def test_the_scripted_hands_drive_through_the_teleop_mapping_and_the_registry_finds_the_sim() -> None:
    clock = Clock()
    sim = LiveSim(LiveSimConfig(task="A", seed=4), clock)
    hands = ScriptedHands(sim, clock=clock)
    moved = np.zeros(4)
    for _ in range(60):  # 2 s at 30 Hz
        clock.t += 1 / 30
        sim.observe()
        delta = hands.action()
        moved += np.abs(sim.apply(delta))
    assert moved.sum() > 0  # the operator reached for the cargo
    live.register("sim", sim)
    try:
        assert live.lookup("sim") is sim
    finally:
        live.unregister("sim", sim)
    assert live.lookup("sim") is None
