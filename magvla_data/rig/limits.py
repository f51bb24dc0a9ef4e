"""The safety limits every manipulator command passes, in one shape: the teleoperation mapping, the policy's
runtime and the drivers all limit with ``ArmLimits``.

    target (..., 2) ticks ─► clamp into the workspace box ─► cap the step at max speed x period ─► clamp again

``ArmLimits`` is one arm's box and speed; ``teleop.ArmMappingConfig`` *is* an ``ArmLimits`` (the mapping's fields
added), so rig.yaml states each arm's limits once and the policy's actions pass exactly the operator's.
``SafetyLimits`` is both arms, optionally inside a state envelope (the demonstrations' range). The uMp driver
clamps once more to the device's own travel (``ManipulatorConfig``, in ``ArmLimits`` of three axes).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from magvla_data.errors import BadInput, ConfigError


def limit_target(
    current_ticks: np.ndarray,
    target_ticks: np.ndarray,
    workspace_min_ticks: Sequence[float],
    workspace_max_ticks: Sequence[float],
    max_step_ticks: float,
) -> np.ndarray:
    """The next commanded position (..., D) of each arm toward ``target_ticks`` (..., D) from ``current_ticks``.

    The target is clamped into the workspace box, the step toward it is capped at ``max_step_ticks`` (Euclidean,
    per arm; = max speed x period), and the result is clamped into the box again (a no-op when the current
    position is inside the convex box). Clamping the target first lets an arm at the box's edge still slide along
    it at full speed.
    """
    if isinstance(current_ticks, np.ndarray) and current_ticks.ndim == 1 and np.ndim(target_ticks) == 1:
        fast = _limit_one(current_ticks, target_ticks, workspace_min_ticks, workspace_max_ticks, max_step_ticks)
        if fast is not None:
            return fast
    lo, hi = np.asarray(workspace_min_ticks, dtype=float), np.asarray(workspace_max_ticks, dtype=float)
    current = np.asarray(current_ticks, dtype=float)
    step = np.clip(np.asarray(target_ticks, dtype=float), lo, hi) - current
    norm = np.linalg.norm(step, axis=-1, keepdims=True)
    cap = max(float(max_step_ticks), 0.0)
    step = np.where(norm > cap, step * (cap / np.maximum(norm, 1e-12)), step)
    return np.clip(current + step, lo, hi)


def _limit_one(
    current_ticks: np.ndarray,
    target_ticks: Any,
    workspace_min_ticks: Sequence[float],
    workspace_max_ticks: Sequence[float],
    max_step_ticks: float,
) -> np.ndarray | None:
    """``limit_target`` of one arm (1 or 2 axes, finite values) in scalars, the same operations value for value (each
    control tick of every arm passes here: numpy's per-call dispatch on 2-vectors cost more than the arithmetic);
    None for anything else (NaN, infinities, other shapes), which the array path handles."""
    current = current_ticks.tolist()
    target = [float(x) for x in target_ticks]
    lo, hi = [float(x) for x in workspace_min_ticks], [float(x) for x in workspace_max_ticks]
    if not len(current) == len(target) == len(lo) == len(hi) <= 2 or not all(map(math.isfinite, current + target)):
        return None  # (three axes: numpy's norm may sum them in another order)
    step = [min(max(x, a), b) - c for x, a, b, c in zip(target, lo, hi, current, strict=True)]
    size = math.sqrt(sum(x * x for x in step))
    cap = max(float(max_step_ticks), 0.0)
    if size > cap:
        scale = cap / max(size, 1e-12)
        step = [x * scale for x in step]
    return np.array([min(max(c + x, a), b) for c, x, a, b in zip(current, step, lo, hi, strict=True)])


@dataclass(frozen=True)
class ArmLimits:
    """Where one arm may be commanded and how fast.

    Args:
        workspace_min_ticks: Lower bound of commanded positions, ticks: (x, y) for the mapping and the policy,
            (x, y, z) for a driver.
        workspace_max_ticks: Upper bound, ticks, as many axes.
        max_speed_ticks_s: Largest commanded speed, ticks/s.
    """

    workspace_min_ticks: tuple[float, ...] = (500.0, 500.0)
    workspace_max_ticks: tuple[float, ...] = (19500.0, 19500.0)
    max_speed_ticks_s: float = 1500.0

    def __post_init__(self) -> None:
        name = type(self).__name__
        lo, hi = np.asarray(self.workspace_min_ticks, dtype=float), np.asarray(self.workspace_max_ticks, dtype=float)
        if lo.ndim != 1 or lo.shape != hi.shape or lo.shape[0] not in (2, 3):
            raise ConfigError(f"{name}.workspace_min_ticks and workspace_max_ticks need 2 (x, y) or 3 (x, y, z) values")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (lo < hi).all()):
            raise ConfigError(f"{name}.workspace_min_ticks must be below workspace_max_ticks on every axis")
        if not self.max_speed_ticks_s > 0:
            raise ConfigError(f"{name}.max_speed_ticks_s must be > 0, got {self.max_speed_ticks_s!r}")

    @property
    def axes(self) -> int:
        return len(self.workspace_min_ticks)

    def clamp(self, position_ticks: np.ndarray) -> np.ndarray:
        """``position_ticks`` (..., axes) clamped into the box (NaN stays NaN: an axis left alone)."""
        return np.clip(np.asarray(position_ticks, dtype=float), self.workspace_min_ticks, self.workspace_max_ticks)

    def limit(self, position_ticks: np.ndarray, target_ticks: np.ndarray, dt_s: float) -> np.ndarray:
        """The next commanded position toward ``target_ticks`` over ``dt_s`` (``limit_target``)."""
        max_step = self.max_speed_ticks_s * max(dt_s, 0.0)
        return limit_target(position_ticks, target_ticks, self.workspace_min_ticks, self.workspace_max_ticks, max_step)

    def arm_limits(self) -> ArmLimits:
        """Just the limits (a mapping config's, without its mapping fields)."""
        return ArmLimits(self.workspace_min_ticks, self.workspace_max_ticks, self.max_speed_ticks_s)


@dataclass(frozen=True)
class SafetyLimits:
    """The limits every policy action passes, per arm (left, right): each arm's own ``ArmLimits``.

    Args:
        arms: Each arm's limits, left then right (a rig's mappings are ``ArmLimits``).
        envelope_ticks: (low (4,), high (4,)) that targets are clamped into before the arms' limits, e.g. the
            demonstrations' state range (``within``); None: none.
    """

    arms: tuple[ArmLimits, ArmLimits] = (ArmLimits(), ArmLimits())
    envelope_ticks: tuple[tuple[float, ...], tuple[float, ...]] | None = None

    def __post_init__(self) -> None:
        if len(self.arms) != 2 or not all(isinstance(a, ArmLimits) and a.axes == 2 for a in self.arms):
            raise ConfigError("SafetyLimits.arms must be two (x, y) ArmLimits (left, right)")
        object.__setattr__(self, "arms", tuple(a.arm_limits() for a in self.arms))

    @classmethod
    def of_mappings(cls, mappings: Sequence[ArmLimits]) -> SafetyLimits:
        """The limits of a rig's two teleoperation mappings (left, right), each arm its own."""
        if len(mappings) != 2:
            raise BadInput(f"SafetyLimits needs the two arms' mappings, got {len(mappings)}")
        return cls((mappings[0], mappings[1]))

    def within(self, low_ticks: np.ndarray, high_ticks: np.ndarray) -> SafetyLimits:
        """These limits with a state envelope: each target is first clamped into ``low_ticks`` .. ``high_ticks``
        (4,: x_left, y_left, x_right, y_right), then passes the arms' own limits as before, so an arm outside the
        envelope goes back toward it at no more than its speed limit, never by a jump."""
        lo, hi = np.asarray(low_ticks, dtype=float).reshape(4), np.asarray(high_ticks, dtype=float).reshape(4)
        if not (lo <= hi).all():
            raise BadInput("SafetyLimits.within: low_ticks must not be above high_ticks")
        return replace(self, envelope_ticks=(tuple(lo.tolist()), tuple(hi.tolist())))

    def limit(self, position_ticks: np.ndarray, delta_ticks: np.ndarray, dt_s: float) -> np.ndarray:
        """Per arm, the target (2, 2) for positions (2, 2) + deltas (2, 2), each arm through its own limits;
        NaN deltas count as 0."""
        position = np.asarray(position_ticks, dtype=float).reshape(2, 2)
        target = position + np.nan_to_num(np.asarray(delta_ticks, dtype=float).reshape(2, 2))
        if self.envelope_ticks is not None:
            lo, hi = (np.asarray(b, dtype=float).reshape(2, 2) for b in self.envelope_ticks)
            target = np.clip(target, lo, hi)
        return np.stack([arm.limit(position[i], target[i], dt_s) for i, arm in enumerate(self.arms)])


def arm_state_ticks(manipulators: Sequence[Any]) -> np.ndarray:
    """The arms' latest reported (x, y) positions, (2n,) ticks: x_left, y_left, x_right, y_right — the state a
    policy observes and ``command_arms`` moves from."""
    return np.concatenate([np.asarray(m.read().position_ticks, dtype=float)[:2] for m in manipulators])


def command_arms(
    manipulators: Sequence[Any], state_ticks: np.ndarray, targets_ticks: np.ndarray, dt_s: float, um_per_tick: float
) -> None:
    """Send each arm to its limited target (n, 2) at the speed that reaches it in one control period; ``state_ticks``
    (2n,) are the arms' positions."""
    for arm, m in enumerate(manipulators):
        distance = float(np.linalg.norm(targets_ticks[arm] - state_ticks[2 * arm : 2 * arm + 2]))
        m.move_absolute(np.array([*targets_ticks[arm], np.nan]), speed_um_s=max(1.0, distance * um_per_tick / dt_s))


def command_limited(
    manipulators: Sequence[Any],
    state_ticks: np.ndarray,
    action_ticks: np.ndarray,
    limits: SafetyLimits,
    dt_s: float,
    um_per_tick: float,
    arms: Sequence[int] = (0, 1),
) -> tuple[np.ndarray, bool]:
    """One control step of an action: the targets of ``arms`` for state + ``action_ticks`` (both (4,)) within
    ``limits`` (n, 2), sent to those arms (``command_arms``); and whether the limits changed them (clipped). The
    one path from an action to the arms, for the control loop (``magvla_model.control``) and the stepped
    simulator (``sim.env``)."""
    chosen = list(arms)
    targets = limits.limit(state_ticks, action_ticks, dt_s)[chosen]  # (n, 2)
    own = state_ticks.reshape(2, 2)[chosen].reshape(-1)
    command_arms([manipulators[i] for i in chosen], own, targets, dt_s, um_per_tick)
    wanted = (state_ticks + action_ticks).reshape(2, 2)[chosen]
    return targets, not np.allclose(targets, wanted, atol=1e-6)
