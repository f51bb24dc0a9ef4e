"""Permanent magnets on the manipulators: point-dipole field with an analytic gradient.

Each manipulator carries an axially magnetised N52 cylinder whose centre sits ``height_um`` above the phantom
plane. Its magnetisation axis is tilted ``tilt_deg`` from the vertical (0 = pointing straight down at the sample)
towards the azimuth ``azimuth_deg`` in the plane. The far field of a uniformly magnetised cylinder is that of a
point dipole with moment ``|m| = Br * V / mu0``; ``tests/sim/test_magnets.py`` checks it against magpylib's exact
cylinder solution within 5 % at distances >= 2x the magnet size.

Conventions: SI inside this module (metres, tesla, A m^2, newtons). Positions passed in are (N, 3) arrays.

    B(r)      = mu0 / (4 pi) * (3 r_hat (r_hat . m) - m) / |r|^3
    dB_i/dr_j = 3 mu0 / (4 pi |r|^5) * (m_i r_j + m_j r_i + (m . r) d_ij - 5 (m . r) r_i r_j / |r|^2)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from magvla_data.errors import ConfigError

MU0 = 4e-7 * math.pi  # vacuum permeability, T m / A
_K = MU0 / (4.0 * math.pi)  # 1e-7
_3K = 3.0 * _K  # the gradient's factor, as the vectorised formula computes it


@dataclass(frozen=True)
class MagnetConfig:
    """One axially magnetised permanent magnet carried by a manipulator.

    Args:
        diameter_mm: Cylinder diameter in millimetres.
        length_mm: Cylinder length along its magnetisation axis in millimetres.
        remanence_t: Remanent flux density Br in tesla (N52 ~ 1.43 T).
        height_um: Height of the magnet centre above the phantom plane in micrometres.
        tilt_deg: Angle between the magnetisation and the downward vertical, degrees (0 = points at the sample).
        azimuth_deg: In-plane direction the magnetisation tilts towards, degrees from +x.
    """

    diameter_mm: float = 3.0
    length_mm: float = 3.0
    remanence_t: float = 1.43
    height_um: float = 3000.0
    tilt_deg: float = 0.0
    azimuth_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("diameter_mm", "length_mm", "remanence_t", "height_um"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"MagnetConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.tilt_deg <= 180.0:
            raise ConfigError(f"MagnetConfig.tilt_deg must be in [0, 180], got {self.tilt_deg!r}")

    @property
    def size_m(self) -> float:
        """The larger of diameter and length, metres (the 'magnet size' of the validity rule)."""
        return max(self.diameter_mm, self.length_mm) * 1e-3

    @property
    def volume_m3(self) -> float:
        return math.pi * (self.diameter_mm * 1e-3 / 2.0) ** 2 * self.length_mm * 1e-3

    @property
    def moment_am2(self) -> np.ndarray:
        """Dipole moment vector (3,) in A m^2: |m| = Br V / mu0 along the tilted axis."""
        magnitude = self.remanence_t * self.volume_m3 / MU0
        tilt, az = math.radians(self.tilt_deg), math.radians(self.azimuth_deg)
        direction = np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), -math.cos(tilt)])
        return magnitude * direction


def field_and_gradient_at(
    point_m: np.ndarray, sources_m: np.ndarray, moments_am2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Superposed B (3,) and dB/dr (3, 3) at one point from one or two dipoles (sources (K, 3), moments (K, 3)).

    The simulator's hot path (one robot, two magnets, 240 Hz) in scalar arithmetic, as numpy's per-call dispatch
    on 3-vectors cost more than the arithmetic. Each dipole's terms are formed and summed in the order the
    vectorised formula's ``einsum`` takes them (a 3-term dot product as ``(x0 + x2) + x1``), so the values are the
    vectorised ones bit for bit (tests/sim/test_magnets.py holds that formula and checks it).
    """
    if len(sources_m) not in (1, 2):
        raise ValueError(f"field_and_gradient_at takes one or two dipoles (the rig's magnets), got {len(sources_m)}")
    px, py, pz = point_m.tolist()
    fields, grads = [], []
    for (sx, sy, sz), m in zip(sources_m.tolist(), moments_am2.tolist(), strict=True):
        r = (px - sx, py - sy, pz - sz)
        r2 = (r[0] * r[0] + r[2] * r[2]) + r[1] * r[1]
        inv_r2 = 1.0 / r2
        inv_r3 = inv_r2 / math.sqrt(r2)
        m_dot_r = (m[0] * r[0] + m[2] * r[2]) + m[1] * r[1]
        c = m_dot_r * inv_r2
        w = _3K * inv_r3 * inv_r2
        e = w * m_dot_r * inv_r2
        fields.append([inv_r3 * ((3.0 * r[i]) * c - m[i]) for i in range(3)])
        grads.append(([[w * m[i] * r[j] for j in range(3)] for i in range(3)],
                      [[w * r[i] * m[j] for j in range(3)] for i in range(3)],
                      w * m_dot_r,
                      [[e * r[i] * r[j] for j in range(3)] for i in range(3)]))  # fmt: skip
    if len(fields) == 1:
        (a, b, diagonal, e5), field = grads[0], fields[0]
    else:  # two terms: a sum of two is the same in either order
        (a0, b0, d0, f0), (a1, b1, d1, f1) = grads
        a = [[a0[i][j] + a1[i][j] for j in range(3)] for i in range(3)]
        b = [[b0[i][j] + b1[i][j] for j in range(3)] for i in range(3)]
        diagonal = d0 + d1
        e5 = [[f0[i][j] + f1[i][j] for j in range(3)] for i in range(3)]
        field = [fields[0][i] + fields[1][i] for i in range(3)]
    grad = [
        [((a[i][j] + b[i][j]) + (diagonal if i == j else 0.0)) - 5.0 * e5[i][j] for j in range(3)] for i in range(3)
    ]
    return np.array([_K * x for x in field]), np.array(grad)
