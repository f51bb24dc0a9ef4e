"""Sensapex uMp manipulators through the ``sensapex`` SDK (extra ``hardware``).

Facts this driver is built on (``sensapex`` 1.504): ``UMP.get_ump(address, group)`` is a process-wide singleton;
positions are floats in micrometres; ``get_pos(timeout=0)`` answers from the SDK's cache (updated by the device
while it moves and by the SDK's 30 ms poll thread); ``goto_pos`` starts an absolute move but first does a blocking
position read and interrupts the previous move, so teleoperation streams RELATIVE steps (``take_step``) and reads
the cache. A background watchdog asks the device itself every ``watchdog_s``; an SDK error or timeout marks the
device lost, and every later call raises ``DeviceLostError``.

Every SDK name used here is listed in ``SDK_NAMES`` (a test checks them against the pinned real package).

Safety: every command is clamped to ``max_speed_um_s`` and to the workspace box; a relative step whose target
would leave the box is shortened to the box.
"""

from __future__ import annotations

import importlib
import os
import threading
import time
import warnings
from types import ModuleType
from typing import Any

import numpy as np

from magvla_data.contract import ARMS
from magvla_data.rig.config import ManipulatorConfig
from magvla_data.rig.interfaces import DeviceLostError, ManipulatorState

# what this driver uses of sensapex 1.504.3
SDK_NAMES = {
    "sensapex": ("UMP", "UMError"),
    "sensapex.UMP": ("get_ump", "list_devices", "get_device", "_lib"),
    "sensapex.SensapexDevice": ("get_pos", "take_step", "goto_pos", "stop"),
}


# the SDK warns on every retried read before it raises; the driver reports the error itself, in one line
warnings.filterwarnings("ignore", message="UM Error", category=UserWarning, module="sensapex")


class HardwareSDKMissing(RuntimeError):
    """A vendor SDK is not installed; the message says what to install."""


def import_sensapex() -> ModuleType:
    try:
        return importlib.import_module("sensapex")
    except ImportError:
        raise HardwareSDKMissing(
            "the Sensapex SDK is missing: pip install 'magvla[hardware]' (it ships libum for Linux x86-64)"
        ) from None


LIBUM_ENV = "MAGVLA_LIBUM"


def open_ump(address: str, group: int) -> Any:
    """The SDK's process-wide UMP handle.

    ``$MAGVLA_LIBUM`` names a libum to load instead of the one inside the sensapex wheel (a newer SDK build, or
    the stand-in the tests use: the real libum broadcasts UDP on the Sensapex network as soon as it is opened).
    """
    sensapex = import_sensapex()
    override = os.environ.get(LIBUM_ENV)
    if override and getattr(sensapex.UMP._lib, "_name", None) != override:
        import ctypes

        try:
            sensapex.UMP._lib = ctypes.CDLL(override)
        except OSError as exc:
            raise HardwareSDKMissing(f"${LIBUM_ENV}={override}: cannot load it ({exc})") from None
    try:
        return sensapex.UMP.get_ump(address=address.encode(), group=group)
    except sensapex.UMError as exc:
        raise DeviceLostError(f"cannot open the Sensapex network at {address} group {group}: {exc}") from None


class SensapexManipulator:
    """One uMp behind the ``Manipulator`` interface (positions in ticks)."""

    def __init__(
        self, name: str, ump: Any, config: ManipulatorConfig, um_per_tick: float, watchdog_s: float = 0.5
    ) -> None:
        self.name = name
        self.um_per_tick = um_per_tick
        self.max_speed_um_s = config.max_speed_um_s
        self.max_acceleration_um_s2 = config.max_acceleration_um_s2
        self.config = config
        self._sensapex = import_sensapex()
        self._ump = ump
        try:
            devices = list(ump.list_devices())
        except self._sensapex.UMError as exc:
            raise DeviceLostError(f"{name}: cannot list Sensapex devices: {exc}") from None
        if config.device_id not in devices:
            seen = ", ".join(map(str, devices)) or "none"
            raise DeviceLostError(f"{name}: Sensapex device {config.device_id} not found (devices seen: {seen})")
        self._dev = ump.get_device(config.device_id)
        self.limits = config.limits(um_per_tick)  # the device's travel (x, y, z) and speed
        self._lost: str | None = None
        self._seq = 0
        self._last: np.ndarray | None = None
        self._lock = threading.Lock()
        try:
            self._axes = len(self._dev.get_pos(timeout=-1))  # uMp-3 or uMp-4: goto_pos wants one value per axis
        except self._sensapex.UMError as exc:
            raise DeviceLostError(f"{name}: Sensapex device {config.device_id} does not answer: {exc}") from None
        self._target_ticks = self._read_ticks(timeout_ms=-1)
        self._stop_watchdog = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, args=(watchdog_s,), daemon=True, name=f"{name}-dog")
        self._watchdog.start()

    # -- reading ---------------------------------------------------------------------------------------------
    def _read_ticks(self, timeout_ms: int) -> np.ndarray:
        try:
            pos_um = self._dev.get_pos(timeout=timeout_ms)
        except self._sensapex.UMError as exc:
            self._mark_lost(f"manipulator {self.name!r} lost: {exc}")
            raise DeviceLostError(self._lost) from None
        pos = np.full(3, np.nan)
        pos[: min(3, len(pos_um))] = np.asarray(pos_um[:3], dtype=float) / self.um_per_tick
        return pos

    def _mark_lost(self, reason: str) -> None:
        with self._lock:
            if self._lost is None:
                self._lost = reason

    def _check(self) -> None:
        if self._lost is not None:
            raise DeviceLostError(self._lost)

    def _watch(self, period_s: float) -> None:
        while not self._stop_watchdog.wait(period_s):
            try:
                self._read_ticks(timeout_ms=200)  # asks the device if the cache is older than 200 ms
            except DeviceLostError:
                return

    def read(self) -> ManipulatorState:
        self._check()
        pos = self._read_ticks(timeout_ms=0)
        if self._last is None or not np.array_equal(pos, self._last):
            self._seq += 1
            self._last = pos
        busy = bool(np.any(np.abs(self._target_ticks - pos) > 0.5))
        return ManipulatorState(host_ns=time.monotonic_ns(), seq=self._seq, position_ticks=pos, busy=busy)

    # -- commands --------------------------------------------------------------------------------------------
    def _speed(self, speed_um_s: float) -> float:
        return float(min(max(speed_um_s, 1.0), self.max_speed_um_s))  # the SDK warns below 1 um/s

    def move_relative(self, delta_ticks: np.ndarray, speed_um_s: float) -> None:
        self._check()
        delta = np.nan_to_num(np.asarray(delta_ticks, dtype=float)[:3], nan=0.0)
        target = self.limits.clamp(self._target_ticks + delta)
        step_ticks = target - self._target_ticks
        if not np.any(step_ticks):
            return
        try:
            self._dev.take_step(
                list(step_ticks * self.um_per_tick),
                self._speed(speed_um_s),
                max_acceleration=int(self.max_acceleration_um_s2),
            )
        except self._sensapex.UMError as exc:
            self._mark_lost(f"manipulator {self.name!r} lost: {exc}")
            raise DeviceLostError(self._lost) from None
        self._target_ticks = target

    def move_absolute(self, position_ticks: np.ndarray, speed_um_s: float) -> None:
        self._check()
        p = np.asarray(position_ticks, dtype=float)[:3]
        target = np.where(np.isnan(p), np.nan, self.limits.clamp(p))
        dest = [*(target * self.um_per_tick), *[np.nan] * (self._axes - 3)]  # the SDK wants one value per axis
        try:
            with np.errstate(invalid="ignore", divide="ignore"):  # the SDK's speed maths meets the NaN axes
                self._dev.goto_pos(
                    dest, self._speed(speed_um_s), linear=True, max_acceleration=int(self.max_acceleration_um_s2)
                )
        except self._sensapex.UMError as exc:
            self._mark_lost(f"manipulator {self.name!r} lost: {exc}")
            raise DeviceLostError(self._lost) from None
        self._target_ticks = np.where(np.isnan(target), self._target_ticks, target)

    def stop(self) -> None:
        try:
            self._dev.stop()
        except self._sensapex.UMError as exc:
            self._mark_lost(f"manipulator {self.name!r} lost: {exc}")
            raise DeviceLostError(self._lost) from None
        with self._lock:
            self._target_ticks = self._last.copy() if self._last is not None else self._target_ticks

    def close(self) -> None:
        self._stop_watchdog.set()
        self._watchdog.join(timeout=2.0)


def open_manipulators(config: Any) -> tuple[SensapexManipulator, SensapexManipulator]:
    """Both arms of a rig config (``RigConfig``: left, right) on the SDK's one UMP handle."""
    ump = open_ump(config.sensapex_address, config.sensapex_group)
    left, right = (
        SensapexManipulator(f"{arm}_manipulator", ump, config.manipulators[i], config.um_per_tick)
        for i, arm in enumerate(ARMS)
    )
    return left, right
