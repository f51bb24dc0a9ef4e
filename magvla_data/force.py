"""Haptic force feedback on the Touch: virtual walls at each arm's workspace limits, a detent at the clutch.

    hand (3,) mm ──► ArmMapping: where the arm would go, unclamped ──► past the workspace box by d (2,) ticks
      ──► back to the hand: d_mm = pinv(gain) d (3,) mm ──► F = -k d_mm - b (v . n) n   (n = d_mm / |d_mm|, v into
      the wall only) ──► + detent pulse when the clutch engages or releases ──► |F| <= max_n ──► Touch.set_force

Forces are in the Touch's own frame (x right, y up, z towards the user), the frame the hand positions are read in,
so a wall pushes the hand back the way it came. The force is zero while the clutch is released (after the release
detent), when the device is lost, and whenever no episode is being recorded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from magvla_data.errors import ConfigError

TOUCH_CONTINUOUS_N = 0.88  # the Touch's continuous exertable force (datasheet); every cap stays below it
DETENT_AXIS = np.array([0.0, 1.0, 0.0])  # the detent is a short upward tick of the stylus


@dataclass(frozen=True)
class ForceFeedbackConfig:
    """Force feedback of one Touch (rig.yaml: ``haptics.<arm>.force_feedback``).

    Args:
        walls: Render virtual walls at the arm's workspace limits.
        stiffness_n_per_mm: Wall spring, N per mm the hand is past the wall.
        damping: Wall damping, N per mm/s of hand speed into the wall.
        max_n: Cap on the force's magnitude, N; at most the Touch's continuous 0.88 N.
        detent_n: Size of the pulse when the clutch engages or releases, N (0 turns it off).
        detent_s: Length of that pulse, s.
    """

    walls: bool = True
    stiffness_n_per_mm: float = 0.1
    damping: float = 0.001
    max_n: float = 0.5
    detent_n: float = 0.2
    detent_s: float = 0.03

    def __post_init__(self) -> None:
        for name in ("stiffness_n_per_mm", "damping", "detent_n", "detent_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"force_feedback.{name} must be a finite number >= 0, got {value!r}")
        if not (math.isfinite(self.max_n) and 0 < self.max_n <= TOUCH_CONTINUOUS_N):
            raise ConfigError(f"force_feedback.max_n must be in (0, {TOUCH_CONTINUOUS_N}] N, got {self.max_n!r}")
        if self.detent_n > self.max_n:
            raise ConfigError("force_feedback.detent_n must not exceed max_n")

    @property
    def active(self) -> bool:
        return self.walls or self.detent_n > 0


class HapticForce:
    """The force one Touch renders, updated at every control tick."""

    def __init__(self, config: ForceFeedbackConfig) -> None:
        self.config = config
        self._engaged = False
        self._detent_until_s = -1.0
        self._last_hand: np.ndarray | None = None
        self._last_t: float | None = None

    def update(self, overshoot_mm: np.ndarray | None, hand_mm: np.ndarray, engaged: bool, t_s: float) -> np.ndarray:
        """The force (3,) N for this tick.

        ``overshoot_mm`` is how far (3,) mm the hand is past the workspace wall (``ArmMapping.wall_overshoot_mm``),
        None or zero inside; ``engaged`` whether the clutch is held; ``t_s`` the master clock in seconds.
        """
        cfg = self.config
        hand = np.asarray(hand_mm, dtype=float)
        velocity = np.zeros(3)
        if self._last_hand is not None and self._last_t is not None and t_s > self._last_t:
            velocity = (hand - self._last_hand) / (t_s - self._last_t)
        self._last_hand, self._last_t = hand.copy(), t_s
        if engaged != self._engaged and cfg.detent_n > 0:
            self._detent_until_s = t_s + cfg.detent_s
        self._engaged = engaged
        force: np.ndarray = np.zeros(3)
        if engaged and cfg.walls and overshoot_mm is not None:
            d = np.nan_to_num(np.asarray(overshoot_mm, dtype=float), nan=0.0)
            depth = float(np.linalg.norm(d))
            if depth > 0:
                n = d / depth
                into = max(0.0, float(velocity @ n))
                force = -cfg.stiffness_n_per_mm * d - cfg.damping * into * n
        if t_s < self._detent_until_s:
            force = force + cfg.detent_n * DETENT_AXIS
        return cap(force, cfg.max_n)

    def reset(self) -> None:
        self._engaged, self._detent_until_s, self._last_hand, self._last_t = False, -1.0, None, None


def cap(force_n: np.ndarray, max_n: float) -> np.ndarray:
    """``force_n`` scaled down to at most ``max_n`` N (never above the Touch's continuous force)."""
    f = np.nan_to_num(np.asarray(force_n, dtype=float), nan=0.0)
    limit = min(float(max_n), TOUCH_CONTINUOUS_N)
    norm = float(np.linalg.norm(f))
    if norm <= limit:
        return f
    scaled = f * (limit / norm)
    while float(np.linalg.norm(scaled)) > limit:  # the rounding of the scaling can land one ulp above the limit
        scaled = scaled * (1.0 - 1e-15)
    return scaled
