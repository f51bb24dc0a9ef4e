"""Norms and clamps of small vectors and single numbers for the hot loops: the simulator's physics and scripted
operator, and the arm mapping that every manipulator command passes.

numpy's ``linalg.norm`` and ``clip`` spend ~3-4 us a call in Python-level dispatch, which on 2-vectors at 240 Hz
was a sixth of the simulator's time. These return the same values bit for bit: ``linalg.norm`` of a real 1-D
float64 array computes ``sqrt(v.dot(v))``, and ``clip`` of one number is ``min(max(x, lo), hi)``.
"""

from __future__ import annotations

import math

import numpy as np


def norm(v: np.ndarray) -> float:
    """``np.linalg.norm(v)`` of a real 1-D float64 array, bit for bit."""
    return math.sqrt(v.dot(v))


def clamp(x: float, lo: float, hi: float) -> float:
    """``np.clip(x, lo, hi)`` of one number, bit for bit (NaN stays NaN)."""
    return float(min(max(x, lo), hi))
