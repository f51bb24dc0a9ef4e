"""Norms and clamps of small vectors and single numbers for the hot loops: the simulator's physics and scripted
operator, and the arm mapping that every manipulator command passes.

numpy's ``linalg.norm`` and ``clip`` pay a Python-level dispatch on every call, which on 2-vectors at 240 Hz is
a noticeable share of the simulator's time (docs/benchmarks.md, "Simulator"). These return the same values bit for
bit: ``linalg.norm`` of a real 1-D float64 array computes ``sqrt(v.dot(v))``, and ``clip`` of one number is
``min(max(x, lo), hi)``.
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
