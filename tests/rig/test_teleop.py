import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from magvla_data.rig.interfaces import DeviceLostError
from magvla_data.rig.teleop import ArmMapping, ArmMappingConfig, TeleopLoop
from magvla_data.sim.devices import SimClock, SimHaptic, SimManipulator

CFG = ArmMappingConfig(
    scale_ticks_per_mm=200.0,
    workspace_min_ticks=(1000.0, 2000.0),
    workspace_max_ticks=(9000.0, 8000.0),
    max_speed_ticks_s=1500.0,
    deadband_mm=0.05,
)

hand = st.tuples(*(st.floats(-200, 200, allow_nan=False) for _ in range(3)))
step = st.tuples(hand, st.sampled_from([0, 1, 3]), st.floats(0.001, 0.05))


@settings(max_examples=200, deadline=None)
@given(start=st.tuples(st.floats(-1e5, 1e5), st.floats(-1e5, 1e5)), steps=st.lists(step, min_size=1, max_size=60))
def test_commands_never_leave_the_workspace_or_exceed_the_speed(start, steps) -> None:
    mapping = ArmMapping.start(CFG, np.array(start))
    lo, hi = np.array(CFG.workspace_min_ticks), np.array(CFG.workspace_max_ticks)
    previous = mapping.command_ticks.copy()
    assert (previous >= lo).all() and (previous <= hi).all()
    for hand_mm, buttons, dt in steps:
        cmd = mapping.update(np.array(hand_mm), buttons, dt)
        assert (cmd.target_ticks >= lo - 1e-9).all() and (cmd.target_ticks <= hi + 1e-9).all()
        assert np.linalg.norm(cmd.target_ticks - previous) <= CFG.max_speed_ticks_s * dt + 1e-6
        np.testing.assert_allclose(cmd.delta_ticks, cmd.target_ticks - previous, atol=1e-9)
        previous = cmd.target_ticks


def test_hand_displacement_maps_with_scale_and_axes() -> None:
    mapping = ArmMapping.start(ArmMappingConfig(deadband_mm=0.0), np.array([5000.0, 5000.0]))
    mapping.update(np.array([0.0, 0.0, 0.0]), 1, 0.01)
    for _ in range(200):
        cmd = mapping.update(np.array([2.0, 30.0, -1.0]), 1, 0.01)  # hand y (vertical) is not mapped
    np.testing.assert_allclose(cmd.target_ticks, [5400.0, 4800.0])


def test_clutch_freezes_and_recentres() -> None:
    mapping = ArmMapping.start(ArmMappingConfig(deadband_mm=0.0), np.array([5000.0, 5000.0]))
    mapping.update(np.zeros(3), 1, 0.01)
    for _ in range(100):
        mapping.update(np.array([1.0, 0.0, 0.0]), 1, 0.01)
    here = mapping.command_ticks.copy()
    for _ in range(50):  # released: the hand moves back, the arm stays
        cmd = mapping.update(np.array([-20.0, 0.0, 0.0]), 0, 0.01)
        assert not cmd.engaged
    np.testing.assert_allclose(mapping.command_ticks, here)
    for _ in range(100):  # re-engaged at -20 mm: moving +1 mm from there moves the arm +200 ticks
        cmd = mapping.update(np.array([-19.0, 0.0, 0.0]) if _ else np.array([-20.0, 0.0, 0.0]), 1, 0.01)
    np.testing.assert_allclose(cmd.target_ticks, here + [200.0, 0.0])


def test_deadband_ignores_tremor() -> None:
    mapping = ArmMapping.start(ArmMappingConfig(deadband_mm=0.2), np.array([5000.0, 5000.0]))
    mapping.update(np.zeros(3), 1, 0.01)
    rng = np.random.default_rng(0)
    for _ in range(100):
        cmd = mapping.update(rng.normal(0, 0.03, 3), 1, 0.01)
    np.testing.assert_allclose(cmd.target_ticks, [5000.0, 5000.0])


def test_hand_target_inverts_the_mapping() -> None:
    mapping = ArmMapping.start(ArmMappingConfig(deadband_mm=0.0), np.array([5000.0, 5000.0]))
    mapping.update(np.array([1.0, 2.0, 3.0]), 1, 0.01)
    target = mapping.hand_target_for(np.array([5600.0, 4700.0]), np.array([1.0, 2.0, 3.0]))
    for _ in range(300):
        cmd = mapping.update(target, 1, 0.01)
    np.testing.assert_allclose(cmd.target_ticks, [5600.0, 4700.0], atol=1e-6)


def test_mapping_config_rejects_bad_fields() -> None:
    with pytest.raises(ValueError, match="axis_matrix"):
        ArmMappingConfig(axis_matrix=((1.0, 0.0, 0.0), (2.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match="workspace_min_ticks"):
        ArmMappingConfig(workspace_min_ticks=(10.0, 10.0), workspace_max_ticks=(5.0, 20.0))


def test_lost_haptic_device_stops_both_manipulators() -> None:
    clock = SimClock()
    haptics = (SimHaptic("l", clock), SimHaptic("r", clock))
    manips = (SimManipulator("ml", clock, np.full(3, 5000.0)), SimManipulator("mr", clock, np.full(3, 5000.0)))
    mappings = tuple(ArmMapping.start(ArmMappingConfig(deadband_mm=0.0), m.read().position_ticks) for m in manips)
    loop = TeleopLoop(haptics, manips, mappings)
    for h in haptics:
        h.set(np.zeros(3), 1)
    loop.tick(0.01)
    for h in haptics:
        h.set(np.array([10.0, 0.0, 0.0]), 1)
    for _ in range(20):
        loop.tick(0.01)
        for m in manips:
            clock.advance(0.01 / 2)
            m.advance(0.01)
    assert all(np.linalg.norm(m.velocity_ticks_s) > 0 for m in manips)
    haptics[1].lose()
    with pytest.raises(DeviceLostError):
        loop.tick(0.01)
    for m in manips:
        np.testing.assert_allclose(m.target_ticks, m.position_ticks)
        assert np.linalg.norm(m.velocity_ticks_s) == 0.0


@settings(max_examples=300, deadline=None)
@given(
    current=st.lists(st.floats(-2000, 22000), min_size=2, max_size=2),
    target=st.lists(st.floats(-1e6, 1e6) | st.sampled_from([float("nan"), float("inf")]), min_size=2, max_size=2),
    cap=st.sampled_from([0.0, 1.0, 37.5, 150.0, 1e9]),
)
def test_one_arms_limit_in_scalars_is_the_array_paths_bit_for_bit(current, target, cap) -> None:
    """Every manipulator command passes ``limit_target``; its scalar path for one arm takes the array path's
    values exactly, and leaves NaN and infinities to it."""
    from magvla_data.rig.limits import _limit_one, limit_target

    lo, hi = (500.0, 500.0), (19500.0, 19500.0)
    cur, tgt = np.array(current), np.array(target)
    fast = _limit_one(cur, tgt, lo, hi, cap)
    step = np.clip(tgt, lo, hi) - cur
    size = np.linalg.norm(step, axis=-1, keepdims=True)
    reference = np.clip(cur + np.where(size > cap, step * (cap / np.maximum(size, 1e-12)), step), lo, hi)
    if not np.isfinite(tgt).all():
        assert fast is None
    else:
        assert fast is not None and np.array_equal(fast, reference)
    assert np.array_equal(limit_target(cur, tgt, lo, hi, cap), reference, equal_nan=True)
