"""Haptic displacement (mm) -> manipulator translation (ticks), with the safety limits every command passes.

One mapping per arm, used unchanged by the hardware recorder and the simulated rig:

    hand (3,) mm ─ clutch? ─► displacement from the clutch anchor ─ deadband ─► axis matrix (2x3) * scale
        ─► target = anchor target + translation ─► clamp to workspace ─► rate-limit to max speed ─► command

- Clutch: while the clutch button is held the arm follows the hand; releasing freezes the arm; re-engaging
  re-centres (the hand's new position becomes the anchor, the arm continues from where it is).
- Deadband: hand motion smaller than ``deadband_mm`` from the last accepted hand position is ignored (tremor).
- Limits: the mapping config is the arm's ``ArmLimits`` (``magvla_data/rig/limits.py``): every commanded position
  lies inside ``workspace_min_ticks``..``workspace_max_ticks`` and no step exceeds ``max_speed_ticks_s * dt``.
  ``tests/test_teleop.py`` checks both with hypothesis.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from magvla_data.errors import ConfigError
from magvla_data.rig.interfaces import DeviceLostError, HapticDevice, HapticSample, Manipulator
from magvla_data.rig.limits import ArmLimits
from magvla_data.vec import norm


@dataclass(frozen=True)
class ArmMappingConfig(ArmLimits):
    """Mapping and limits of one arm: its ``ArmLimits`` (workspace box and speed, ``magvla_data/rig/limits.py``)
    and how the hand drives it.

    Args:
        scale_ticks_per_mm: Manipulator ticks per millimetre of hand displacement.
        axis_matrix: 2x3 matrix from hand (x, y, z) mm to manipulator (x, y); default: hand x -> x, hand z -> y
            (pushing the stylus away from you moves the magnet up on screen).
        clutch_button: Bitmask of the button that engages the arm (0 = always engaged).
        deadband_mm: Hand motion below this is ignored, mm.
        workspace_min_ticks: Lower (x, y) bound for commanded positions, ticks (``ArmLimits``).
        workspace_max_ticks: Upper (x, y) bound for commanded positions, ticks (``ArmLimits``).
        max_speed_ticks_s: Largest commanded speed, ticks/s (``ArmLimits``).
    """

    scale_ticks_per_mm: float = 200.0
    axis_matrix: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (1.0, 0.0, 0.0),
        (0.0, 0.0, 1.0),
    )
    clutch_button: int = 1
    deadband_mm: float = 0.05

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.axes != 2:
            raise ConfigError("ArmMappingConfig.workspace_min_ticks and workspace_max_ticks need 2 values (x, y)")
        if not self.scale_ticks_per_mm > 0:
            raise ConfigError(f"ArmMappingConfig.scale_ticks_per_mm must be > 0, got {self.scale_ticks_per_mm!r}")
        a = np.asarray(self.axis_matrix, dtype=float)
        if a.shape != (2, 3) or not np.isfinite(a).all() or np.linalg.matrix_rank(a) < 2:
            raise ConfigError("ArmMappingConfig.axis_matrix must be a finite 2x3 matrix of rank 2")
        if self.clutch_button < 0:
            raise ConfigError(f"ArmMappingConfig.clutch_button must be >= 0, got {self.clutch_button!r}")
        if self.deadband_mm < 0:
            raise ConfigError(f"ArmMappingConfig.deadband_mm must be >= 0, got {self.deadband_mm!r}")

    def clutch_pressed(self, buttons: int) -> bool:
        """Whether the clutch button is down in ``buttons`` (an arm without one, ``clutch_button`` 0, has no press:
        it is always engaged in teleoperation and never handed over in a rollout)."""
        return bool(self.clutch_button and buttons & self.clutch_button)

    def engaged(self, buttons: int) -> bool:
        """Whether the hand drives the arm: always without a clutch button, else while it is pressed."""
        return self.clutch_button == 0 or self.clutch_pressed(buttons)

    @functools.cached_property
    def gain(self) -> np.ndarray:
        """(2, 3) ticks per mm (read-only; computed once)."""
        gain = self.scale_ticks_per_mm * np.asarray(self.axis_matrix, dtype=float)
        gain.setflags(write=False)
        return gain

    @functools.cached_property
    def hand_per_tick(self) -> np.ndarray:
        """(3, 2) mm per tick: the pseudo-inverse of ``gain`` (read-only; computed once, the scripted operator
        asks for it at every step)."""
        inverse = np.linalg.pinv(self.gain)
        inverse.setflags(write=False)
        return inverse


def move_arms(
    manipulators: Sequence[Manipulator], limits: Sequence[ArmLimits], delta_ticks: np.ndarray, dt_s: float
) -> np.ndarray:
    """Move both arms by ``delta_ticks`` (4,: x_left, y_left, x_right, y_right) through each arm's workspace and
    speed limits (``ArmLimits.limit``, the speed applied over ``dt_s``); returns the delta (4,) actually commanded.

    Each arm goes to its limited target at the speed that reaches it in ``dt_s``; NaN counts as 0.
    """
    delta = np.nan_to_num(np.asarray(delta_ticks, dtype=float).reshape(2, 2))
    applied = np.zeros((2, 2))
    for arm, (manip, cfg) in enumerate(zip(manipulators, limits, strict=True)):
        state = np.asarray(manip.read().position_ticks[:2], dtype=float)
        target = cfg.limit(state, state + delta[arm], dt_s)
        applied[arm] = target - state
        distance = norm(applied[arm])
        if distance > 0:
            speed_um_s = max(1.0, distance * manip.um_per_tick / max(dt_s, 1e-3))
            manip.move_absolute(np.array([*target, np.nan]), speed_um_s=speed_um_s)
    return applied.reshape(4)


@dataclass
class ArmCommand:
    """What the mapping asks the manipulator to do at one control tick."""

    target_ticks: np.ndarray  # (2,) absolute commanded (x, y)
    delta_ticks: np.ndarray  # (2,) relative step from the previous command
    engaged: bool


@dataclass
class ArmMapping:
    """Stateful haptic -> manipulator mapping of one arm."""

    config: ArmMappingConfig
    command_ticks: np.ndarray  # (2,) last commanded position
    _anchor_hand_mm: np.ndarray | None = field(default=None, repr=False)
    _anchor_cmd_ticks: np.ndarray | None = field(default=None, repr=False)
    _last_hand_mm: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def start(cls, config: ArmMappingConfig, position_ticks: np.ndarray) -> ArmMapping:
        """A mapping that starts from the arm's current (x, y) position (clamped into the workspace)."""
        return cls(config=config, command_ticks=config.clamp(np.asarray(position_ticks[:2], dtype=float)))

    def engaged(self, buttons: int) -> bool:
        return self.config.engaged(buttons)

    def restart(self, position_ticks: np.ndarray) -> None:
        """The arm was moved by other means (a new scene laid out, another controller): continue from
        ``position_ticks`` (clamped into the workspace), re-anchoring on the hand at the next update."""
        self.command_ticks = self.config.clamp(np.asarray(position_ticks[:2], dtype=float))
        self._anchor_hand_mm = None

    def update(self, hand_mm: np.ndarray, buttons: int, dt_s: float) -> ArmCommand:
        """Map one hand sample to the next command; ``dt_s`` is the time since the previous update."""
        cfg = self.config
        hand = np.asarray(hand_mm, dtype=float)
        if not self.engaged(buttons) or not np.isfinite(hand).all():
            self._anchor_hand_mm = None
            return ArmCommand(self.command_ticks.copy(), np.zeros(2), engaged=False)
        if self._anchor_hand_mm is None or self._anchor_cmd_ticks is None or self._last_hand_mm is None:
            # (re-)engage: re-centre on the current hand position
            self._anchor_hand_mm = hand.copy()
            self._anchor_cmd_ticks = self.command_ticks.copy()
            self._last_hand_mm = hand.copy()
        if norm(hand - self._last_hand_mm) >= cfg.deadband_mm:
            self._last_hand_mm = hand.copy()
        target = self._anchor_cmd_ticks + cfg.gain @ (self._last_hand_mm - self._anchor_hand_mm)
        return self._limited(target, dt_s)

    def _limited(self, target_ticks: np.ndarray, dt_s: float) -> ArmCommand:
        new = self.config.limit(self.command_ticks, target_ticks, dt_s)
        delta = new - self.command_ticks
        self.command_ticks = new
        return ArmCommand(new.copy(), delta, engaged=True)

    def wall_overshoot_mm(self, hand_mm: np.ndarray) -> np.ndarray:
        """How far (3,) mm the hand is past the workspace wall: where it would send the arm, unclamped, minus the
        box, mapped back to the hand (zero inside the box and while the clutch is released)."""
        if self._anchor_hand_mm is None or self._anchor_cmd_ticks is None:
            return np.zeros(3)
        cfg = self.config
        target = self._anchor_cmd_ticks + cfg.gain @ (np.asarray(hand_mm, dtype=float) - self._anchor_hand_mm)
        over = target - cfg.clamp(target)
        return cfg.hand_per_tick @ over

    def hand_target_for(self, command_ticks: np.ndarray, hand_mm: np.ndarray) -> np.ndarray:
        """Where the hand must go (3,) mm for the arm to reach ``command_ticks`` (2,), given the current hand.

        This is the inverse an experienced operator has learnt; the scripted operator uses it. It is exact for
        the current clutch anchor and keeps the hand's out-of-plane component where it is.
        """
        pinv = self.config.hand_per_tick  # (3, 2)
        if self._anchor_hand_mm is None or self._anchor_cmd_ticks is None:
            anchor_hand, anchor_cmd = np.asarray(hand_mm, dtype=float), self.command_ticks
        else:
            anchor_hand, anchor_cmd = self._anchor_hand_mm, self._anchor_cmd_ticks
        return anchor_hand + pinv @ (np.asarray(command_ticks, dtype=float) - anchor_cmd)


def send(manipulator: Manipulator, config: ArmMappingConfig, command: ArmCommand) -> None:
    """An engaged, non-zero command to its manipulator: the relative step (z untouched) at the mapping's max speed."""
    if command.engaged and np.any(command.delta_ticks != 0.0):
        delta = np.array([command.delta_ticks[0], command.delta_ticks[1], np.nan])
        manipulator.move_relative(delta, config.max_speed_ticks_s * manipulator.um_per_tick)


@dataclass
class TeleopTick:
    """What one control tick read and commanded, per arm (left, right)."""

    haptic: tuple[HapticSample, HapticSample]
    commands: tuple[ArmCommand, ArmCommand]


class TeleopLoop:
    """Reads both haptic devices, maps them and streams relative moves to both manipulators.

    The same loop runs on the hardware and on the simulated rig. A DeviceLostError from any device stops both
    manipulators at once and is re-raised for the caller to end the episode.
    """

    def __init__(
        self,
        haptics: tuple[HapticDevice, HapticDevice],
        manipulators: tuple[Manipulator, Manipulator],
        mappings: tuple[ArmMapping, ArmMapping],
    ) -> None:
        self.haptics = haptics
        self.manipulators = manipulators
        self.mappings = mappings

    def tick(self, dt_s: float) -> TeleopTick:
        try:
            samples = (self.haptics[0].read(), self.haptics[1].read())
            commands = []
            for sample, mapping, manip in zip(samples, self.mappings, self.manipulators, strict=True):
                cmd = mapping.update(sample.position_mm, sample.buttons, dt_s)
                send(manip, mapping.config, cmd)
                commands.append(cmd)
        except DeviceLostError:
            self.stop_all()
            raise
        return TeleopTick(haptic=samples, commands=(commands[0], commands[1]))

    def stop_all(self) -> None:
        """Stop every manipulator, ignoring ones that are already gone."""
        for manip in self.manipulators:
            with contextlib.suppress(DeviceLostError):
                manip.stop()
