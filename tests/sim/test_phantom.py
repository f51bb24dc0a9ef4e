import numpy as np
import pytest

from magvla_data.sim.phantom import FOV_UM, PhantomConfig, build_phantom


def test_turning_angle_strictly_increases_from_a_to_c() -> None:
    angles = [build_phantom(t).centreline.cumulative_turning_deg() for t in "ABC"]
    assert angles[0] < angles[1] < angles[2]
    np.testing.assert_allclose(angles, [45.0, 90.0, 135.0], atol=1e-6)


@pytest.mark.parametrize("task", "ABC")
def test_channel_fits_the_field_of_view(task: str) -> None:
    walls = np.vstack(build_phantom(task).walls_um)
    assert (walls >= 0).all()
    assert (walls[:, 0] <= FOV_UM[0]).all() and (walls[:, 1] <= FOV_UM[1]).all()


@pytest.mark.parametrize("task", "ABC")
def test_walls_stay_half_a_width_from_the_centreline(task: str) -> None:
    phantom = build_phantom(task)
    expected = phantom.config.channel_width_um / 2 + phantom.config.wall_thickness_um / 2
    for wall in phantom.walls_um[:2]:
        for p in wall:
            _, lateral = phantom.centreline.project(p)
            assert abs(abs(lateral) - expected) < 1.0


def test_goal_region_is_the_end_of_the_channel() -> None:
    phantom = build_phantom("B")
    path = phantom.centreline
    assert phantom.in_goal(path.point_at(path.length_um - 10.0))
    assert not phantom.in_goal(path.point_at(phantom.goal_start_s_um - 10.0))
    outside = path.point_at(path.length_um - 100.0) + np.array([1000.0, 0.0])
    assert not phantom.in_goal(outside)


def test_project_gives_arc_length_and_side() -> None:
    path = build_phantom("A").centreline
    p = path.point_at(500.0)
    s, lat = path.project(p + np.array([0.0, -30.0]))  # up on screen = left of an eastward heading
    assert s == pytest.approx(500.0)
    assert lat == pytest.approx(30.0)


def test_unknown_task_is_rejected() -> None:
    with pytest.raises(ValueError, match="unknown task"):
        build_phantom("D")


def test_phantom_config_validates() -> None:
    with pytest.raises(ValueError, match="channel_width_um"):
        PhantomConfig(channel_width_um=-1.0)


@pytest.mark.parametrize("task", "ABC")
def test_project_per_axis_is_the_vectorised_projection_bit_for_bit(task: str) -> None:
    path = build_phantom(task).centreline
    rng = np.random.default_rng(0)
    for p in rng.uniform(-500.0, 9000.0, (2000, 2)):
        rel = p[None, :] - path.seg_start
        t = np.minimum(np.maximum(np.einsum("ni,ni->n", rel, path.seg_dir), 0.0), path.seg_len)
        foot = path.seg_start + path.seg_dir * t[:, None]
        i = int(np.argmin(np.einsum("ni,ni->n", p - foot, p - foot)))
        d, r = path.seg_dir[i], p - foot[i]
        assert path.project(p) == (float(path.s_at_point[i] + t[i]), -float(d[0] * r[1] - d[1] * r[0]))
