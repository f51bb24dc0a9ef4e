"""Device interfaces shared by the real drivers and the simulated rig.

Everything the recorder, the teleoperation mapping and the closed-loop runtime touch goes through these three
protocols, so one code path drives both the lab rig and the simulator.

Time: every sample carries ``host_ns`` (the master clock, ``time.monotonic_ns()`` on hardware or the simulated
clock), ``device_time_s`` where the device reports its own time (else ``None``) and a per-device sequence number.

Units: haptic positions in millimetres (device frame), manipulator positions in ticks (``um_per_tick`` converts),
camera frames as (960, 1280, 3) RGB uint8.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

FRAME_HEIGHT_PX = 960
FRAME_WIDTH_PX = 1280


class DeviceLostError(RuntimeError):
    """A device stopped answering (unplugged, timed out, powered off)."""


@dataclass(frozen=True)
class HapticSample:
    """One reading of a haptic device: stylus tip position (3,) mm and the button bitmask."""

    host_ns: int
    seq: int
    position_mm: np.ndarray  # (3,)
    buttons: int
    device_time_s: float | None = None


@dataclass(frozen=True)
class ManipulatorState:
    """One position report of a manipulator: (3,) ticks (x, y, z) and whether a move is in progress."""

    host_ns: int
    seq: int
    position_ticks: np.ndarray  # (3,)
    busy: bool
    device_time_s: float | None = None


@dataclass(frozen=True)
class CameraFrame:
    """One microscope frame: (H, W, 3) RGB uint8 with its capture time."""

    host_ns: int
    seq: int
    image: np.ndarray  # (960, 1280, 3) uint8
    device_time_s: float | None = None


@runtime_checkable
class HapticDevice(Protocol):
    """A haptic input device (Geomagic Touch or the simulated hand)."""

    name: str

    def read(self) -> HapticSample:
        """The latest sample; raises DeviceLostError when the device is gone."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class Manipulator(Protocol):
    """A micromanipulator carrying a magnet (Sensapex uMp or the simulated one)."""

    name: str
    um_per_tick: float
    max_speed_um_s: float
    max_acceleration_um_s2: float

    def read(self) -> ManipulatorState:
        """The latest position report (cached, updated every ~20-30 ms); raises DeviceLostError."""
        ...

    def move_relative(self, delta_ticks: np.ndarray, speed_um_s: float) -> None:
        """Start a relative move by (3,) ticks (NaN leaves an axis alone) at up to ``speed_um_s``."""
        ...

    def move_absolute(self, position_ticks: np.ndarray, speed_um_s: float) -> None:
        """Start a move to (3,) ticks (NaN leaves an axis alone) at up to ``speed_um_s``."""
        ...

    def stop(self) -> None:
        """Stop at once."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class Camera(Protocol):
    """The top-down microscope camera."""

    name: str
    fps: float

    def read(self) -> CameraFrame:
        """The next frame (blocks until it is captured); raises DeviceLostError."""
        ...

    def close(self) -> None: ...


class KeySource(Protocol):
    """The operator's keyboard as the control loops read it (``cli/keys.py`` has the terminal's)."""

    def poll(self) -> str | None:
        """The next key pressed, if any (never blocks)."""
        ...
