"""The simulator stepped by its caller (rig/simulated.py, as LeRobot's ``magvla_sim`` robot drives it) on an injected
clock: the physics follows the clock and never jumps, moves pass the rig's limits, the scripted hands drive through
the teleop mappings, and a held success lays out the next layout."""

import numpy as np
import pytest

from magvla_data.errors import BadInput
from magvla_data.rig.limits import arm_state_ticks
from magvla_data.rig.simulated import (
    LiveSimulator,
    ScriptedHands,
    SimulatedCamera,
    SimulatedManipulator,
    simulated_rig_config,
)
from magvla_data.rig.teleop import move_arms
from magvla_data.sim.rig import SimRig, SimRigConfig


class Clock:
    """Seconds (``clock()``) and the same time in ns (``clock.ns()``)."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def ns(self) -> int:
        return round(self.t * 1e9)


def _stepped(task: str, seed: int, clock: Clock, hold_s: float = 1.0) -> LiveSimulator:
    return LiveSimulator(
        simulated_rig_config(task, seed, hold_s), operator=False, clock_ns=clock.ns, next_scene_after_s=hold_s
    )


def test_the_physics_follows_the_clock_and_never_jumps() -> None:
    clock = Clock()
    sim = _stepped("A", 2, clock)
    camera = SimulatedCamera(sim, paced=False)
    clock.t += 0.1
    frame = camera.read()  # unpaced: no waiting; the scene as it is now
    assert sim.rig.t_s == pytest.approx(0.1, abs=sim.rig.world.dt_s)
    assert frame.image.shape == (960, 1280, 3) and frame.image.dtype == np.uint8 and camera.dropped_frames == 0
    before = sim.rig.t_s
    clock.t += 5.0  # the caller stalled: at most 0.25 s more
    sim.catch_up()
    assert 0.25 - 2 * sim.rig.world.dt_s <= sim.rig.t_s - before <= 0.25 + 1e-9
    assert sim._thread.ident is None  # stepped by its caller: no thread of its own


def test_the_rig_config_is_the_simulated_rigs_own() -> None:
    config = simulated_rig_config("B", 3, 0.7)
    sim = SimRigConfig()
    assert config.simulated and all(m.simulated for m in config.manipulators) and config.camera.simulated
    assert config.mapping == sim.mapping and config.simulator.seed == 3 and config.simulator.hold_s == 0.7
    live = LiveSimulator(config, operator=False)
    assert live.rig.config.manipulator == sim.manipulator  # the same arms as `magvla record --backend sim`
    assert (config.camera.width, config.camera.height) == (sim.render.width_px, sim.render.height_px)


def test_a_move_beyond_the_speed_limit_is_cut_to_it() -> None:
    clock = Clock()
    sim = _stepped("B", 1, clock)
    arms = (SimulatedManipulator(sim, 0), SimulatedManipulator(sim, 1))
    clock.t += 0.1
    sim.catch_up()
    applied = move_arms(arms, sim.config.mapping, np.array([1e6, 0.0, np.nan, 0.0]), 0.1)
    limit = sim.config.mapping[0].max_speed_ticks_s * 0.1
    assert 0 < applied[0] <= limit + 1e-6 and applied[2] == 0.0  # NaN counts as 0


def test_the_scripted_hands_drive_the_arms_through_the_teleop_mapping_as_the_recorded_operator_does() -> None:
    clock = Clock()
    sim = _stepped("A", 4, clock)
    arms = (SimulatedManipulator(sim, 0), SimulatedManipulator(sim, 1))
    hands = ScriptedHands(sim, clock=clock)
    moved = np.zeros(4)
    for _ in range(60):  # 2 s at 30 Hz
        clock.t += 1 / 30
        sim.catch_up()
        moved += np.abs(move_arms(arms, sim.config.mapping, hands.action(), 1 / 30))
    assert moved.sum() > 0  # the operator reached for the cargo
    assert (
        np.abs(arm_state_ticks(arms) - arm_state_ticks(SimRig(SimRigConfig(task="A", seed=4)).manipulators)).max() > 1
    )


def test_a_success_held_for_hold_s_lays_out_the_next_layout_and_the_hands_follow() -> None:
    clock = Clock()
    sim = _stepped("A", 5, clock, hold_s=0.5)
    first = sim.rig
    first_layout = arm_state_ticks(first.manipulators)
    hands = ScriptedHands(sim, clock=clock)
    arms = (SimulatedManipulator(sim, 0), SimulatedManipulator(sim, 1))
    for _ in range(30 * 60):  # the scripted operator finishes task A well within a minute
        clock.t += 1 / 30
        sim.catch_up()
        if sim.scene:
            break
        move_arms(arms, sim.config.mapping, hands.action(), 1 / 30)
    assert sim.scene == 1 and sim.seed == 6 and sim.rig is not first
    assert first.ground_truth.held_in_goal(first.t_s, 0.5)
    assert sim.rig.t_s < 0.1  # the new scene's time starts again
    next_layout = arm_state_ticks(SimRig(SimRigConfig(task="A", seed=6)).manipulators)
    np.testing.assert_allclose(arm_state_ticks(arms), next_layout, atol=1.0)  # where the new layout put them
    assert not np.allclose(next_layout, first_layout)
    assert np.abs(hands.action()).max() < 50  # a new operator for the new scene: no jump from the old one's hands
    assert hands._rig is sim.rig


def test_a_bad_next_scene_hold_is_refused() -> None:
    with pytest.raises(BadInput, match="next_scene_after_s must be > 0"):
        LiveSimulator(simulated_rig_config("A"), operator=False, next_scene_after_s=0.0)
