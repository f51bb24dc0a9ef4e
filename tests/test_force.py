"""Haptic force feedback: walls at the workspace limits in the Touch's frame, the clutch detent, the caps."""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from magvla_data.force import TOUCH_CONTINUOUS_N, ForceFeedbackConfig, HapticForce, cap
from magvla_data.rig.teleop import ArmMapping, ArmMappingConfig

MAPPING = ArmMappingConfig(
    scale_ticks_per_mm=100.0,
    axis_matrix=((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),  # hand x -> arm x, hand z -> arm y
    clutch_button=1,
    workspace_min_ticks=(0.0, 0.0),
    workspace_max_ticks=(1000.0, 1000.0),
)
NO_DETENT = ForceFeedbackConfig(stiffness_n_per_mm=0.1, damping=0.0, max_n=0.8, detent_n=0.0)


def _engaged_mapping(start_ticks=(500.0, 500.0)) -> ArmMapping:
    m = ArmMapping.start(MAPPING, np.array(start_ticks))
    m.update(np.zeros(3), buttons=1, dt_s=0.01)  # the clutch anchors the hand at 0
    return m


def test_inside_the_workspace_there_is_no_wall() -> None:
    m = _engaged_mapping()
    np.testing.assert_allclose(m.wall_overshoot_mm(np.array([4.0, 0.0, -4.0])), 0.0)
    assert np.all(HapticForce(NO_DETENT).update(m.wall_overshoot_mm(np.zeros(3)), np.zeros(3), True, 0.0) == 0)


@pytest.mark.parametrize(
    ("hand", "expected"),
    [
        ([7.0, 0.0, 0.0], [-0.2, 0.0, 0.0]),  # 2 mm past the +x wall (arm x 1200 > 1000): pushed back along -x
        ([-6.0, 0.0, 0.0], [0.1, 0.0, 0.0]),  # 1 mm past the -x wall
        ([0.0, 0.0, 8.0], [0.0, 0.0, -0.3]),  # hand z drives arm y: 3 mm past +y, pushed back along -z
        ([0.0, 5.0, 0.0], [0.0, 0.0, 0.0]),  # hand y moves no arm axis: no wall there
    ],
)
def test_walls_push_the_hand_back_in_the_touch_frame(hand: list[float], expected: list[float]) -> None:
    m = _engaged_mapping()
    over = m.wall_overshoot_mm(np.array(hand))
    force = HapticForce(NO_DETENT).update(over, np.array(hand), True, 0.0)
    np.testing.assert_allclose(force, expected, atol=1e-9)


def test_damping_resists_motion_into_the_wall_only() -> None:
    cfg = ForceFeedbackConfig(stiffness_n_per_mm=0.1, damping=0.01, max_n=0.8, detent_n=0.0)
    m = _engaged_mapping()
    h = HapticForce(cfg)
    h.update(m.wall_overshoot_mm(np.array([6.0, 0, 0])), np.array([6.0, 0, 0]), True, 0.0)
    into = h.update(m.wall_overshoot_mm(np.array([7.0, 0, 0])), np.array([7.0, 0, 0]), True, 0.1)  # 10 mm/s in
    assert into[0] == pytest.approx(-0.2 - 0.01 * 10.0)
    out = h.update(m.wall_overshoot_mm(np.array([6.5, 0, 0])), np.array([6.5, 0, 0]), True, 0.2)  # moving out
    assert out[0] == pytest.approx(-0.15)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-400, 400), min_size=3, max_size=3),
    st.floats(0.01, 0.88),
    st.floats(0, 10),
    st.booleans(),
)
@example(hand=[0.0, 0.0, 169.0], max_n=0.88, stiffness=0.0, engaged=True)  # scaling to the cap once gave 0.88 + 1 ulp
def test_the_force_never_exceeds_max_n(hand: list[float], max_n: float, stiffness: float, engaged: bool) -> None:
    cfg = ForceFeedbackConfig(stiffness_n_per_mm=stiffness, damping=0.05, max_n=max_n, detent_n=min(0.1, max_n))
    m = _engaged_mapping()
    h = HapticForce(cfg)
    for t, scale in enumerate((0.5, 1.0)):
        force = h.update(m.wall_overshoot_mm(np.array(hand) * scale), np.array(hand) * scale, engaged, t * 0.01)
        assert np.linalg.norm(force) <= max_n + 1e-9 and np.linalg.norm(force) <= TOUCH_CONTINUOUS_N


def test_released_clutch_means_zero_after_a_short_detent() -> None:
    cfg = ForceFeedbackConfig(stiffness_n_per_mm=0.1, damping=0.0, max_n=0.5, detent_n=0.2, detent_s=0.03)
    h = HapticForce(cfg)
    wall = np.array([2.0, 0.0, 0.0])
    engage = h.update(wall, np.zeros(3), True, 0.0)
    np.testing.assert_allclose(engage, [-0.2, 0.2, 0.0])  # the wall plus the upward engage detent
    np.testing.assert_allclose(h.update(wall, np.zeros(3), True, 0.05), [-0.2, 0.0, 0.0])  # detent over
    release = h.update(wall, np.zeros(3), False, 0.10)
    np.testing.assert_allclose(release, [0.0, 0.2, 0.0])  # no wall while released; the release detent
    np.testing.assert_allclose(h.update(wall, np.zeros(3), False, 0.14), 0.0)


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match=r"max_n must be in \(0, 0.88\]"):
        ForceFeedbackConfig(max_n=1.5)
    with pytest.raises(ValueError, match="stiffness_n_per_mm must be a finite number"):
        ForceFeedbackConfig(stiffness_n_per_mm=float("nan"))
    with pytest.raises(ValueError, match="detent_n must not exceed max_n"):
        ForceFeedbackConfig(max_n=0.1, detent_n=0.2)
    np.testing.assert_allclose(cap(np.array([3.0, 4.0, 0.0]), 0.5), [0.3, 0.4, 0.0])
    assert np.linalg.norm(cap(np.array([3.0, 4.0, 0.0]), 2.0)) == pytest.approx(TOUCH_CONTINUOUS_N)  # never above
