import math

import magpylib as magpy
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magvla_data.sim.magnets import (
    MagnetConfig,
    dipole_field,
    dipole_field_and_gradient,
    field_and_gradient_at,
    force_on_moment,
)


def _magpylib_cylinder(cfg: MagnetConfig) -> magpy.magnet.Cylinder:
    """The exact cylinder, axis along the config's moment, centred at the origin (SI units)."""
    axis = cfg.moment_am2 / np.linalg.norm(cfg.moment_am2)
    rot, _ = Rotation.align_vectors([axis], [[0.0, 0.0, 1.0]])
    return magpy.magnet.Cylinder(
        polarization=(0.0, 0.0, cfg.remanence_t),
        dimension=(cfg.diameter_mm * 1e-3, cfg.length_mm * 1e-3),
        orientation=rot,
    )


@pytest.mark.parametrize("tilt_deg", [0.0, 35.0, 90.0])
@pytest.mark.parametrize("distance_factor", [2.0, 3.0, 5.0])
def test_dipole_matches_magpylib_cylinder_beyond_twice_the_size(tilt_deg: float, distance_factor: float) -> None:
    cfg = MagnetConfig(tilt_deg=tilt_deg, azimuth_deg=20.0)
    magnet = _magpylib_cylinder(cfg)
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(40, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    points = directions * distance_factor * cfg.size_m
    exact = magnet.getB(points)  # (40, 3) T
    approx = dipole_field(points, np.zeros(3), cfg.moment_am2)
    rel = np.linalg.norm(approx - exact, axis=1) / np.linalg.norm(exact, axis=1)
    assert rel.max() < 0.05, rel.max()


def test_analytic_gradient_matches_finite_differences() -> None:
    cfg = MagnetConfig(tilt_deg=30.0)
    source = np.array([0.001, -0.002, 0.003])
    point = np.array([0.004, 0.0015, 0.0])
    _, grad = dipole_field_and_gradient(point[None], source, cfg.moment_am2)
    h = 1e-8
    numeric = np.zeros((3, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        numeric[:, j] = (
            dipole_field((point + e)[None], source, cfg.moment_am2)[0]
            - dipole_field((point - e)[None], source, cfg.moment_am2)[0]
        ) / (2 * h)
    np.testing.assert_allclose(grad[0], numeric, rtol=1e-5, atol=1e-9)


def test_superposition_helper_equals_sum_of_single_dipoles() -> None:
    cfg = MagnetConfig(tilt_deg=10.0)
    sources = np.array([[0.004, 0.0, 0.003], [-0.005, 0.001, 0.003]])
    moments = np.stack([cfg.moment_am2, MagnetConfig(tilt_deg=60.0).moment_am2])
    point = np.array([0.0005, 0.0002, 0.0])
    b, grad = field_and_gradient_at(point, sources, moments)
    parts = [dipole_field_and_gradient(point[None], s, m) for s, m in zip(sources, moments, strict=True)]
    np.testing.assert_allclose(b, sum(p[0][0] for p in parts), rtol=1e-12)
    np.testing.assert_allclose(grad, sum(p[1][0] for p in parts), rtol=1e-12)


def test_n52_moment_is_br_volume_over_mu0() -> None:
    cfg = MagnetConfig(diameter_mm=3.0, length_mm=3.0)
    expected = 1.43 * math.pi * 0.0015**2 * 0.003 / (4e-7 * math.pi)
    assert np.linalg.norm(cfg.moment_am2) == pytest.approx(expected)
    np.testing.assert_allclose(cfg.moment_am2 / np.linalg.norm(cfg.moment_am2), [0, 0, -1], atol=1e-12)


def test_force_on_field_aligned_moment_points_towards_the_magnet() -> None:
    cfg = MagnetConfig()
    source = np.array([0.0, 0.0, cfg.height_um * 1e-6])
    for angle in np.linspace(0, 2 * np.pi, 12, endpoint=False):
        point = 4e-3 * np.array([math.cos(angle), math.sin(angle), 0.0])
        b, grad = dipole_field_and_gradient(point[None], source, cfg.moment_am2)
        b_plane = b[0] * np.array([1, 1, 0])
        m = 1e-7 * b_plane / np.linalg.norm(b_plane)
        f = force_on_moment(m, grad[0])[:2]
        to_magnet = -point[:2] / np.linalg.norm(point[:2])
        assert np.dot(f, to_magnet) / np.linalg.norm(f) > 0.999


@pytest.mark.parametrize("field_name", ["diameter_mm", "length_mm", "remanence_t", "height_um"])
def test_magnet_config_rejects_non_positive_sizes(field_name: str) -> None:
    with pytest.raises(ValueError, match=field_name):
        MagnetConfig(**{field_name: 0.0})


@pytest.mark.parametrize("dipoles", [1, 2, 3])
def test_the_scalar_hot_path_gives_the_vectorised_values_bit_for_bit(dipoles: int) -> None:
    """The simulator's trajectories (and every number measured on them) stay as they were: the scalar path sums in
    the vectorised formula's order. (On a machine whose numpy sums a 3-term einsum in another order the
    vectorised values differ there too; this says where to look.)"""
    from magvla_data.sim.magnets import _field_and_gradient_vectorised

    rng = np.random.default_rng(dipoles)
    for n in range(3000):
        point = rng.normal(0.0, 0.01, 3)
        sources, moments = rng.normal(0.0, 0.01, (dipoles, 3)), rng.normal(0.0, 1.0, (dipoles, 3))
        if n % 3 == 0:  # the simulator's case: the robot in the plane, in-plane moments along an axis
            point[2], moments[:, 0] = 0.0, 0.0
        b, grad = field_and_gradient_at(point, sources, moments)
        b_ref, grad_ref = _field_and_gradient_vectorised(point, sources, moments)
        assert np.array_equal(b, b_ref) and np.array_equal(grad, grad_ref), n
