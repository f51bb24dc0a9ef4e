import math

import magpylib as magpy
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magvla_data.sim.magnets import _K, MagnetConfig, field_and_gradient_at

# the reference formulas (module docstring of magvla_data/sim/magnets.py), vectorised: what the simulator's scalar
# hot path is checked against


def dipole_field(points_m: np.ndarray, source_m: np.ndarray, moment_am2: np.ndarray) -> np.ndarray:
    """Flux density B (N, 3) in tesla at ``points_m`` (N, 3) from a dipole at ``source_m`` (3,)."""
    r = np.atleast_2d(points_m) - source_m  # (N, 3)
    r2 = np.einsum("ni,ni->n", r, r)  # (N,)
    r_norm = np.sqrt(r2)
    m_dot_r = r @ moment_am2  # (N,)
    inv_r3 = 1.0 / (r2 * r_norm)
    return _K * (3.0 * r * (m_dot_r / r2)[:, None] - moment_am2[None, :]) * inv_r3[:, None]


def dipole_field_and_gradient(
    points_m: np.ndarray, source_m: np.ndarray, moment_am2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """B (N, 3) in T and its Jacobian dB_i/dr_j (N, 3, 3) in T/m from a point dipole."""
    r = np.atleast_2d(points_m) - source_m  # (N, 3)
    r2 = np.einsum("ni,ni->n", r, r)  # (N,)
    r_norm = np.sqrt(r2)
    m = moment_am2
    m_dot_r = r @ m  # (N,)
    inv_r3 = 1.0 / (r2 * r_norm)
    field = _K * (3.0 * r * (m_dot_r / r2)[:, None] - m[None, :]) * inv_r3[:, None]
    inv_r5 = inv_r3 / r2
    eye = np.eye(3)
    grad = (
        np.einsum("i,nj->nij", m, r)
        + np.einsum("ni,j->nij", r, m)
        + m_dot_r[:, None, None] * eye[None]
        - 5.0 * (m_dot_r / r2)[:, None, None] * np.einsum("ni,nj->nij", r, r)
    )
    return field, 3.0 * _K * inv_r5[:, None, None] * grad


def field_and_gradient_vectorised(
    point_m: np.ndarray, sources_m: np.ndarray, moments_am2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The superposed field and gradient of K dipoles, vectorised: the formula ``field_and_gradient_at`` follows."""
    r = point_m[None, :] - sources_m  # (K, 3)
    r2 = np.einsum("ki,ki->k", r, r)  # (K,)
    inv_r2 = 1.0 / r2
    inv_r3 = inv_r2 / np.sqrt(r2)
    m_dot_r = np.einsum("ki,ki->k", moments_am2, r)  # (K,)
    field = _K * np.einsum("k,ki->i", inv_r3, 3.0 * r * (m_dot_r * inv_r2)[:, None] - moments_am2)
    w = 3.0 * _K * inv_r3 * inv_r2  # (K,)
    grad = (
        np.einsum("k,ki,kj->ij", w, moments_am2, r)
        + np.einsum("k,ki,kj->ij", w, r, moments_am2)
        + np.eye(3) * np.dot(w, m_dot_r)
        - 5.0 * np.einsum("k,ki,kj->ij", w * m_dot_r * inv_r2, r, r)
    )
    return field, grad


def force_on_moment(moment_am2: np.ndarray, grad_t_per_m: np.ndarray) -> np.ndarray:
    """Force F = grad(m . B) (3,) in newtons on a fixed moment m (3,) given dB_i/dr_j (3, 3).

    F_j = sum_i m_i dB_i/dr_j.
    """
    return moment_am2 @ grad_t_per_m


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


@pytest.mark.parametrize("dipoles", [1, 2])
def test_the_scalar_hot_path_gives_the_vectorised_values_bit_for_bit(dipoles: int) -> None:
    """The simulator's trajectories (and every number measured on them) stay as they were: the scalar path sums in
    the vectorised formula's order. (On a machine whose numpy sums a 3-term einsum in another order the
    vectorised values differ there too; this says where to look.)"""
    rng = np.random.default_rng(dipoles)
    for n in range(3000):
        point = rng.normal(0.0, 0.01, 3)
        sources, moments = rng.normal(0.0, 0.01, (dipoles, 3)), rng.normal(0.0, 1.0, (dipoles, 3))
        if n % 3 == 0:  # the simulator's case: the robot in the plane, in-plane moments along an axis
            point[2], moments[:, 0] = 0.0, 0.0
        b, grad = field_and_gradient_at(point, sources, moments)
        b_ref, grad_ref = field_and_gradient_vectorised(point, sources, moments)
        assert np.array_equal(b, b_ref) and np.array_equal(grad, grad_ref), n


def test_more_than_two_dipoles_are_refused() -> None:
    with pytest.raises(ValueError, match="one or two dipoles"):
        field_and_gradient_at(np.zeros(3), np.ones((3, 3)), np.ones((3, 3)))
