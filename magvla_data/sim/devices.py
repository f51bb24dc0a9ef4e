"""Simulated devices behind the interfaces of ``magvla_data.rig.interfaces``.

They run on a ``SimClock`` that the rig advances, so a session can run faster than real time or paced to the
wall clock. Each device can be made to fail (``lose()``) so tests can inject faults.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from magvla_data.contract import CAMERA_FPS
from magvla_data.errors import ConfigError
from magvla_data.rig.interfaces import (
    CameraFrame,
    DeviceLostError,
    HapticSample,
    ManipulatorState,
)
from magvla_data.vec import norm


class SimClock:
    """Monotonic simulated master clock in integer nanoseconds."""

    def __init__(self, start_ns: int = 0) -> None:
        self.now_ns = int(start_ns)

    def advance(self, dt_s: float) -> None:
        self.now_ns += round(dt_s * 1e9)

    @property
    def now_s(self) -> float:
        return self.now_ns * 1e-9


class SimHaptic:
    """A simulated Geomagic Touch: the scripted operator sets the stylus position and buttons."""

    def __init__(self, name: str, clock: SimClock, position_mm: np.ndarray | None = None) -> None:
        self.name = name
        self._clock = clock
        self.position_mm = np.zeros(3) if position_mm is None else np.asarray(position_mm, dtype=float).copy()
        self.buttons = 0
        self.force_n: np.ndarray = np.zeros(3)  # what the rig last sent to the device (the scripted hand ignores it)
        self._seq = 0
        self._lost = False
        self._read: deque[HapticSample] = deque(maxlen=4096)  # read since the last drain (as the Touch keeps them)

    def set(self, position_mm: np.ndarray, buttons: int) -> None:
        self.position_mm = np.asarray(position_mm, dtype=float).copy()
        self.buttons = int(buttons)

    def set_force(self, force_n: np.ndarray) -> np.ndarray:
        self.force_n = np.zeros(3) if self._lost else np.asarray(force_n, dtype=float).copy()
        return self.force_n.copy()

    def read(self) -> HapticSample:
        if self._lost:
            raise DeviceLostError(f"haptic device {self.name!r} lost")
        self._seq += 1
        sample = HapticSample(
            host_ns=self._clock.now_ns,
            seq=self._seq,
            position_mm=self.position_mm.copy(),
            buttons=self.buttons,
            device_time_s=self._clock.now_s,
        )
        self._read.append(sample)
        return sample

    def drain(self) -> list[HapticSample]:
        """Every sample read since the last drain, oldest first (the Touch driver's ``drain``)."""
        out = list(self._read)
        self._read.clear()
        return out

    def lose(self) -> None:
        self._lost = True

    def close(self) -> None:
        pass


@dataclass(frozen=True)
class SimManipulatorConfig:
    """Dynamics of a simulated uMp.

    Args:
        um_per_tick: Micrometres per position tick.
        max_speed_um_s: Hardware speed limit, um/s.
        max_acceleration_um_s2: Hardware acceleration limit, um/s^2.
        update_period_s: Interval between position reports, s (the uMp pushes ~20-30 ms updates).
        travel_ticks: Travel range per axis, ticks (0..travel).
    """

    um_per_tick: float = 1.0
    max_speed_um_s: float = 2000.0
    max_acceleration_um_s2: float = 20000.0
    update_period_s: float = 0.025
    travel_ticks: float = 20000.0

    def __post_init__(self) -> None:
        for f in (
            "um_per_tick",
            "max_speed_um_s",
            "max_acceleration_um_s2",
            "update_period_s",
            "travel_ticks",
        ):
            if not getattr(self, f) > 0:
                raise ConfigError(f"SimManipulatorConfig.{f} must be > 0, got {getattr(self, f)!r}")
        if not 0.015 <= self.update_period_s <= 0.05:
            raise ConfigError("SimManipulatorConfig.update_period_s must be within 15-50 ms like the real uMp")


class SimManipulator:
    """A simulated uMp: speed- and acceleration-limited motion towards the commanded target."""

    def __init__(
        self,
        name: str,
        clock: SimClock,
        position_ticks: np.ndarray,
        config: SimManipulatorConfig | None = None,
    ) -> None:
        self.name = name
        self.config = config or SimManipulatorConfig()
        self.um_per_tick = self.config.um_per_tick
        self.max_speed_um_s = self.config.max_speed_um_s
        self.max_acceleration_um_s2 = self.config.max_acceleration_um_s2
        self._clock = clock
        self.position_ticks = np.asarray(position_ticks, dtype=float).copy()  # (3,) true position
        self.target_ticks = self.position_ticks.copy()
        self.velocity_ticks_s = np.zeros(3)
        self._speed_ticks_s = self.max_speed_um_s / self.um_per_tick
        self._report = self._make_report(seq=0)
        self._next_report_ns = clock.now_ns
        self._lost = False
        self.on_stop: Callable[[], None] | None = None

    def _make_report(self, seq: int) -> ManipulatorState:
        return ManipulatorState(
            host_ns=self._clock.now_ns,
            seq=seq,
            position_ticks=np.round(self.position_ticks),
            busy=bool(norm(self.velocity_ticks_s) > 1e-6),
            device_time_s=self._clock.now_s,
        )

    def _check(self) -> None:
        if self._lost:
            raise DeviceLostError(f"manipulator {self.name!r} lost")

    def read(self) -> ManipulatorState:
        self._check()
        return self._report

    def move_relative(self, delta_ticks: np.ndarray, speed_um_s: float) -> None:
        self._check()
        d = np.nan_to_num(np.asarray(delta_ticks, dtype=float), nan=0.0)
        self._set_target(self.target_ticks + d, speed_um_s)

    def move_absolute(self, position_ticks: np.ndarray, speed_um_s: float) -> None:
        self._check()
        p = np.asarray(position_ticks, dtype=float)
        self._set_target(np.where(np.isnan(p), self.target_ticks, p), speed_um_s)

    def _set_target(self, target: np.ndarray, speed_um_s: float) -> None:
        self.target_ticks = np.clip(target, 0.0, self.config.travel_ticks)
        speed = min(max(speed_um_s, 1.0), self.max_speed_um_s)  # the SDK clamps below 1 um/s
        self._speed_ticks_s = speed / self.um_per_tick

    def stop(self) -> None:
        self.target_ticks = self.position_ticks.copy()
        self.velocity_ticks_s[:] = 0.0

    def lose(self) -> None:
        self._lost = True
        self.stop()

    def advance(self, dt_s: float) -> None:
        """Integrate the motion by dt_s and publish a position report when one is due."""
        err = self.target_ticks - self.position_ticks
        dist = norm(err)
        accel = self.max_acceleration_um_s2 / self.um_per_tick
        if dist < 1e-9:
            self.velocity_ticks_s[:] = 0.0
        else:
            # speed that can still brake to rest at the target, limited by the commanded speed
            v_des = min(self._speed_ticks_s, math.sqrt(2.0 * accel * dist), dist / dt_s)
            dv = err / dist * v_des - self.velocity_ticks_s
            dv_norm = norm(dv)
            if dv_norm > accel * dt_s:
                dv *= accel * dt_s / dv_norm
            self.velocity_ticks_s += dv
            self.position_ticks += self.velocity_ticks_s * dt_s
        if self._clock.now_ns >= self._next_report_ns:
            self._report = self._make_report(self._report.seq + 1)
            self._next_report_ns += round(self.config.update_period_s * 1e9)

    def close(self) -> None:
        pass


class SimCamera:
    """The simulated microscope camera: renders the world at 30 Hz on the simulated clock."""

    def __init__(self, name: str, clock: SimClock, render: Callable[[], np.ndarray], fps: float = CAMERA_FPS):
        self.name = name
        self.fps = fps
        self._clock = clock
        self._render = render
        self._seq = 0
        self._lost = False

    def read(self) -> CameraFrame:
        """Capture a frame now (the rig calls this at each frame time of the simulated clock)."""
        if self._lost:
            raise DeviceLostError(f"camera {self.name!r} lost")
        self._seq += 1
        return CameraFrame(
            host_ns=self._clock.now_ns, seq=self._seq, image=self._render(), device_time_s=self._clock.now_s
        )

    def lose(self) -> None:
        self._lost = True

    def close(self) -> None:
        pass
