"""Temporal ensembling (the paper's equation), the safety limits, and the 10 Hz controller."""

import math

import numpy as np
import pytest

from magvla_data.rig.limits import ArmLimits, SafetyLimits
from magvla_data.rig.teleop import ArmMapping, ArmMappingConfig
from magvla_model.policy import NormStats
from magvla_model.runtime import PolicyController, TemporalEnsembler, state_envelope
from tests.model.conftest import make_policy


def test_ensembling_matches_a_hand_computed_case() -> None:
    ens = TemporalEnsembler(decay=0.01)
    a = np.arange(10.0).reshape(5, 2)  # chunk at t_r = 0: a_i = (2i, 2i+1)
    b = 100 + np.arange(10.0).reshape(5, 2)  # chunk at t_r = 2
    ens.add(0, a)
    np.testing.assert_allclose(ens.action(0), a[0])
    np.testing.assert_allclose(ens.action(1), a[1])
    ens.add(2, b)
    # t = 3: chunk a contributes a_3 with i = 3, chunk b contributes b_1 with i = 1
    w_a, w_b = math.exp(-0.01 * 3), math.exp(-0.01 * 1)
    np.testing.assert_allclose(ens.action(3), (w_a * a[3] + w_b * b[1]) / (w_a + w_b))
    # the newest chunk weighs most (the opposite of LeRobot's ACT ensembler)
    assert w_b > w_a
    # t = 5: chunk a covered 0..4 and leaves the buffer; only b_3 remains
    np.testing.assert_allclose(ens.action(5), b[3])
    assert ens.active == 1


def test_ensembling_with_a_large_decay_follows_the_newest_chunk() -> None:
    ens = TemporalEnsembler(decay=50.0)
    ens.add(0, np.zeros((5, 1)))
    ens.add(1, np.ones((5, 1)))
    assert ens.action(1)[0] == pytest.approx(1.0, abs=1e-12)


def test_no_chunk_or_out_of_order_is_an_error() -> None:
    ens = TemporalEnsembler()
    with pytest.raises(ValueError, match="no active chunk"):
        ens.action(0)
    ens.add(3, np.zeros((5, 4)))
    with pytest.raises(ValueError, match="step order"):
        ens.add(2, np.zeros((5, 4)))


def test_safety_limits_clip_speed_and_workspace() -> None:
    lim = SafetyLimits((ArmLimits((500.0, 500.0), (19500.0, 19500.0), max_speed_ticks_s=1000.0),) * 2)
    pos = np.array([[1000.0, 1000.0], [19400.0, 5000.0]])
    delta = np.array([[300.0, 400.0], [90.0, 0.0]])  # 500 ticks in 0.1 s = 5000 ticks/s: too fast
    out = lim.limit(pos, delta, 0.1)
    np.testing.assert_allclose(out[0], [1060.0, 1080.0])  # scaled to 100 ticks
    np.testing.assert_allclose(out[1], [19490.0, 5000.0])
    out = lim.limit(pos, np.array([[0.0, 0.0], [100.0, 0.0]]), 1.0)
    np.testing.assert_allclose(out[1], [19500.0, 5000.0])  # the workspace edge
    assert np.isfinite(lim.limit(pos, np.full((2, 2), np.nan), 0.1)).all()


def test_policy_actions_pass_exactly_the_teleoperation_limits() -> None:
    """SafetyLimits and the teleop ArmMapping give the same command for the same step, edge cases included."""
    cfg = ArmMappingConfig(clutch_button=0, deadband_mm=0.0, max_speed_ticks_s=1000.0)
    lim = SafetyLimits.of_mappings((cfg, cfg))
    rng = np.random.default_rng(0)
    starts = [np.array([19500.0, 5000.0]), np.array([500.0, 500.0]), *rng.uniform(0, 20000, (20, 2))]
    for start in starts:
        for delta in [np.array([300.0, 400.0]), np.array([-900.0, 30.0]), *rng.normal(0, 400, (5, 2))]:
            mapping = ArmMapping.start(cfg, start)
            hand = np.linalg.pinv(cfg.gain) @ delta  # the hand motion that asks for exactly this step
            mapping.update(np.zeros(3), 0, 0.1)
            teleop = mapping.update(hand, 0, 0.1).target_ticks
            policy = lim.limit(np.stack([np.clip(start, 500, 19500)] * 2), np.stack([delta] * 2), 0.1)
            np.testing.assert_allclose(policy[0], teleop, atol=1e-9)
    # at the box's edge an outward diagonal step slides along the edge with the full speed budget
    out = lim.limit(np.array([[19500.0, 5000.0]] * 2), np.array([[300.0, 400.0]] * 2), 0.1)
    np.testing.assert_allclose(out[0], [19500.0, 5100.0])


def test_each_arm_passes_its_own_mappings_limits() -> None:
    """A rig whose arms have different boxes and speeds: each arm's action meets its own mapping's limits."""
    left = ArmMappingConfig(workspace_min_ticks=(500.0, 500.0), workspace_max_ticks=(19500.0, 19500.0))
    right = ArmMappingConfig(
        workspace_min_ticks=(8000.0, 2000.0), workspace_max_ticks=(12000.0, 6000.0), max_speed_ticks_s=200.0
    )
    lim = SafetyLimits.of_mappings((left, right))
    pos = np.array([[11990.0, 3000.0], [11990.0, 3000.0]])
    out = lim.limit(pos, np.array([[100.0, 0.0], [100.0, 0.0]]), 0.1)
    np.testing.assert_allclose(out[0], [12090.0, 3000.0])  # left: 1500 ticks/s allows 150, the box is far
    np.testing.assert_allclose(out[1], [12000.0, 3000.0])  # right: stopped at its own box edge
    out = lim.limit(pos, np.array([[0.0, 100.0], [0.0, 100.0]]), 0.1)
    np.testing.assert_allclose(out[0], [11990.0, 3100.0])
    np.testing.assert_allclose(out[1], [11990.0, 3020.0])  # right: 200 ticks/s allows 20 ticks per 0.1 s
    with pytest.raises(ValueError, match="two arms"):
        SafetyLimits.of_mappings((left,))


def test_the_state_envelope_clamps_targets_and_returns_an_arm_outside_it_at_its_speed() -> None:
    lim = SafetyLimits((ArmLimits(max_speed_ticks_s=1000.0),) * 2)  # 100 ticks per 0.1 s
    env = lim.within(np.array([2000.0, 3000.0, 4000.0, 5000.0]), np.array([9000.0, 9000.0, 9000.0, 9000.0]))
    assert env.arms == lim.arms and lim.envelope_ticks is None  # the arms' own limits stay; lim is unchanged
    inside = np.array([[5000.0, 5000.0], [6000.0, 6000.0]])
    small = np.array([[30.0, -40.0], [-20.0, 10.0]])
    np.testing.assert_allclose(env.limit(inside, small, 0.1), lim.limit(inside, small, 0.1))  # inside: no change
    edge = np.array([[2050.0, 5000.0], [8990.0, 5020.0]])
    out = env.limit(edge, np.array([[-90.0, 0.0], [50.0, -60.0]]), 0.1)
    np.testing.assert_allclose(out, [[2000.0, 5000.0], [9000.0, 5000.0]])  # stopped at the envelope's edges
    # an arm outside the envelope (the left one below x = 2000) is taken back toward it at the speed limit only
    outside = np.array([[500.0, 5000.0], [6000.0, 6000.0]])
    out = env.limit(outside, np.array([[-50.0, 0.0], [0.0, 0.0]]), 0.1)
    np.testing.assert_allclose(out[0], [600.0, 5000.0])
    with pytest.raises(ValueError, match="must not be above"):
        lim.within(np.full(4, 10.0), np.full(4, 5.0))


def test_the_state_envelope_is_the_policys_train_range_widened() -> None:
    stats = NormStats([0.0] * 4, [1.0] * 4, [0.0] * 4, [1.0] * 4, [1000.0, 2000.0, 3000.0, 4000.0], [9000.0] * 4)
    low, high = state_envelope(stats, 250.0)
    np.testing.assert_allclose(low, [750.0, 1750.0, 2750.0, 3750.0])
    np.testing.assert_allclose(high, [9250.0] * 4)
    with pytest.raises(ValueError, match="RUN has no state range"):
        state_envelope(NormStats.identity(), 250.0, "RUN")  # a policy saved before the range was kept
    with pytest.raises(ValueError, match="must be >= 0 ticks"):
        state_envelope(stats, -1.0)


def test_sim_rollout_takes_each_arms_limits_from_the_rig() -> None:
    from magvla_data.sim.rig import SimRig, SimRigConfig
    from magvla_model.rollout import limits_of

    right = ArmMappingConfig(max_speed_ticks_s=300.0)
    rig = SimRig(SimRigConfig(task="A", seed=0, mapping=(ArmMappingConfig(), right)))
    assert limits_of(rig) == SafetyLimits((ArmLimits(), ArmLimits(max_speed_ticks_s=300.0)))


def test_controller_repeats_the_first_frame_and_uses_the_cache() -> None:
    policy = make_policy("act")
    from magvla_model.runtime import ChunkExecutor

    ctl, executor = PolicyController(policy, "Push the cargo into the top outlet."), ChunkExecutor()
    rng = np.random.default_rng(0)
    state = np.array([5000.0, 5000.0, 5000.0, 5000.0])
    actions = []
    for k in range(6):
        ctl.observe(rng.integers(0, 255, (56, 56, 3), dtype=np.uint8), state + k)
        executor.add(k, ctl.infer())
        actions.append(executor.action(k))
    assert all(a is not None and a.shape == (4,) and np.isfinite(a).all() for a in actions)
    assert ctl.cache.misses == 6  # one new frame encoded per step
    assert executor.ensembler.active == 5  # chunks predicted at t = 1..5 still cover t = 5


def test_executor_indexes_late_chunks_by_time_and_holds_when_none_covers_the_step() -> None:
    from magvla_model.rollout_config import Execution
    from magvla_model.runtime import ChunkExecutor

    chunk = np.arange(20.0).reshape(5, 4)  # predicted from the observation at step 3
    for execution in Execution:
        ex = ChunkExecutor(execution)
        assert ex.action(0) is None  # nothing has arrived: the arms hold
        ex.add(3, chunk)
        np.testing.assert_array_equal(ex.action(5), chunk[2])  # arrived late: its action for step 5, not its first
        assert ex.action(8) is None  # run out
    newest = ChunkExecutor(Execution.newest)
    newest.add(0, np.zeros((5, 4)))
    newest.add(2, np.ones((5, 4)))
    np.testing.assert_array_equal(newest.action(3), np.ones(4))


def test_chunk_execution_infers_only_as_the_chunk_runs_out() -> None:
    from magvla_model.rollout_config import Execution
    from magvla_model.runtime import ChunkExecutor

    ex = ChunkExecutor(Execution.chunk)
    assert ex.wants_inference(0, latency_steps=0)
    ex.add(0, np.zeros((5, 4)))  # covers steps 0..4
    assert [ex.wants_inference(t, 0) for t in range(1, 6)] == [False, False, False, False, True]
    assert [ex.wants_inference(t, 2) for t in range(1, 6)] == [False, False, True, True, True]  # arrives in time
    assert all(ChunkExecutor(Execution.ensemble).wants_inference(t, 2) for t in range(6))


def test_an_ensemble_of_policies_executes_the_mean_of_their_chunks() -> None:
    """A seed ensemble: each policy sees the same observation through its own cache, the chunk is their mean."""
    import torch

    first, second = make_policy("act"), make_policy("act")
    with torch.no_grad():  # a second "seed": other decoder weights
        for p in second.head.parameters():
            p.add_(0.05 * torch.randn_like(p))
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 255, (56, 56, 3), dtype=np.uint8) for _ in range(3)]
    state = np.array([5000.0, 5000.0, 5000.0, 5000.0])
    alone = []
    for policy in (first, second):
        ctl = PolicyController(policy, "go")
        for k, frame in enumerate(frames):
            ctl.observe(frame, state + 10 * k)
        alone.append((ctl.infer(), ctl.last_phase_prob))
    assert not np.allclose(alone[0][0], alone[1][0])  # the two differ, so the mean is a real test
    both = PolicyController([first, second], "go")
    for k, frame in enumerate(frames):
        both.observe(frame, state + 10 * k)
    np.testing.assert_allclose(both.infer(), (alone[0][0] + alone[1][0]) / 2, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(both.last_phase_prob, (alone[0][1] + alone[1][1]) / 2, rtol=1e-6)
    assert [c.misses for c in both.caches] == [3, 3]  # each policy encoded each frame once, with its own backbone


def test_an_ensemble_must_see_and_predict_alike() -> None:
    from dataclasses import replace

    from magvla_model.policy import MagVLAPolicy
    from magvla_model.runtime import ensemble_mismatch

    policy = make_policy("act")
    assert ensemble_mismatch([policy, policy]) is None
    other = MagVLAPolicy(replace(policy.config, head=replace(policy.config.head, chunk=8)), policy.stats)
    assert (
        ensemble_mismatch([policy, other])
        == "policy 2 of the ensemble differs from policy 1 in its chunk length: 8 against 5"
    )
    with pytest.raises(ValueError, match="chunk length"):
        PolicyController([policy, other], "go")
    with pytest.raises(ValueError, match="at least one policy"):
        PolicyController([], "go")
