"""Two Geomagic Touch devices through ``pyOpenHaptics`` (extra ``hardware``; needs the OpenHaptics SDK).

``pyOpenHaptics`` wraps one device: its callback decorator begins and ends a frame only on the current device, and
an unknown error code raises KeyError inside the callback, which silently unschedules it; it has no
``hdMakeCurrentDevice``. So this driver opens both named devices with ``hdInitDevice``, starts ONE scheduler and
schedules its own servo callback, which for each device makes it current (``hdMakeCurrentDevice`` through the
library handle ``hd._lib_hd``), begins a frame, reads the transform (position in mm: T[3][0..2]) and the buttons,
sends the commanded force (when force output is on), ends the frame and pops the error stack. An OpenHaptics error
or an exception in the callback turns into ``DeviceLostError`` for the reader, as does a sample older than
``stale_s``; a lost device's force is zero from then on.

Every SDK name used here is listed in ``SDK_NAMES`` (a test checks them against the pinned real package).
"""

from __future__ import annotations

import ctypes
import importlib
import threading
import time
from collections import deque
from types import ModuleType
from typing import Any

import numpy as np

from magvla_data.rig.interfaces import DeviceLostError, HapticSample
from magvla_data.rig.sensapex_uMp import HardwareSDKMissing
from magvla_data.scheduling import device_threads

# what this driver uses of pyOpenHaptics 1.0.1: module functions, constants, and C functions of libHD via _lib_hd
SDK_NAMES = {
    "pyOpenHaptics.hd": ("init_device", "get_transform", "get_buttons", "set_force", "close_device",
                         "start_scheduler", "stop_scheduler", "begin_frame", "end_frame", "_lib_hd"),
    "pyOpenHaptics.hd_define": ("HD_BAD_HANDLE", "HD_INVALID_HANDLE", "HD_SUCCESS", "HDCallbackCode", "HDErrorInfo",
                                "HHD", "HDenum", "HD_CALLBACK_CONTINUE", "HD_CALLBACK_DONE",
                                "HD_MAX_SCHEDULER_PRIORITY", "HD_FORCE_OUTPUT"),
    "libHD": ("hdMakeCurrentDevice", "hdScheduleAsynchronous", "hdGetError", "hdEnable"),
}  # fmt: skip


def import_openhaptics() -> tuple[ModuleType, ModuleType]:
    """``pyOpenHaptics.hd`` and ``pyOpenHaptics.hd_define``, or a one-line error saying what to install."""
    try:
        hd = importlib.import_module("pyOpenHaptics.hd")
        hd_define = importlib.import_module("pyOpenHaptics.hd_define")
    except ImportError:
        raise HardwareSDKMissing("pyOpenHaptics is missing: pip install 'magvla[hardware]'") from None
    except OSError:
        raise HardwareSDKMissing(
            "the OpenHaptics SDK (libHD.so) is not installed: install 3D Systems' OpenHaptics for Linux and the "
            "Touch device driver, then run Touch_Setup to name the two devices"
        ) from None
    return hd, hd_define


class TouchPair:
    """Both Touch devices, one scheduler; ``devices[i]`` is the ``HapticDevice`` of arm i (0 left, 1 right).

    Args:
        names: The two device names configured in Touch_Setup.
        stale_s: A device whose last servo sample is older than this counts as lost, s.
        keep_samples: Servo samples kept per device between drains.
        max_force_n: Cap on every force sent (the Touch's continuous force is 0.88 N); None: force output off.
    """

    def __init__(
        self, names: tuple[str, str], stale_s: float = 0.1, keep_samples: int = 4096, max_force_n: float | None = None
    ) -> None:
        hd, hd_define = import_openhaptics()
        self._hd, self._define, self._lib = hd, hd_define, hd._lib_hd
        self._lib.hdMakeCurrentDevice.argtypes = [hd_define.HHD]
        self._lib.hdMakeCurrentDevice.restype = None
        self._lib.hdEnable.argtypes = [hd_define.HDenum]
        self._lib.hdGetError.restype = hd_define.HDErrorInfo
        self._names = names
        self._ids: list[int] = []
        bad = {hd_define.HD_BAD_HANDLE, hd_define.HD_INVALID_HANDLE}
        for name in names:
            handle = hd.init_device(name)
            if handle is None or handle in bad:
                self._pop_errors()
                self._close_ids()
                raise DeviceLostError(f"haptic device {name!r} could not be opened (check Touch_Setup names)")
            self._ids.append(handle)
        self._pop_errors()
        self._max_force_n = max_force_n
        if max_force_n is not None:
            for handle in self._ids:
                self._lib.hdMakeCurrentDevice(handle)
                self._lib.hdEnable(hd_define.HD_FORCE_OUTPUT)
        self._lock = threading.Lock()
        self._latest: list[HapticSample | None] = [None, None]
        self._samples: list[deque[HapticSample]] = [deque(maxlen=keep_samples), deque(maxlen=keep_samples)]
        self._force: list[np.ndarray] = [np.zeros(3), np.zeros(3)]
        self._seq = [0, 0]
        self._failure: str | None = None
        self._stale_ns = int(stale_s * 1e9)
        callback_type = ctypes.CFUNCTYPE(hd_define.HDCallbackCode, ctypes.POINTER(ctypes.c_void_p))
        self._continue, self._done = hd_define.HD_CALLBACK_CONTINUE, hd_define.HD_CALLBACK_DONE
        self._callback = callback_type(self._servo)  # keep a reference: the SDK holds only the pointer
        self._user_data = ctypes.c_void_p()
        with device_threads():  # OpenHaptics' servo thread keeps its priority (magvla_data/scheduling.py)
            hd.start_scheduler()
            self._lib.hdScheduleAsynchronous(
                self._callback, ctypes.byref(self._user_data), hd_define.HD_MAX_SCHEDULER_PRIORITY
            )
        self.devices = (TouchDevice(self, 0), TouchDevice(self, 1))
        self._wait_for_first_samples(timeout_s=1.0)

    def _pop_errors(self) -> list[int]:
        """Every error code on OpenHaptics' error stack (which hdGetError pops), oldest first."""
        codes = []
        for _ in range(64):
            code = int(self._lib.hdGetError().errorCode)
            if code == self._define.HD_SUCCESS:
                break
            codes.append(code)
        return codes

    def _wait_for_first_samples(self, timeout_s: float) -> None:
        """Block until the servo loop has read both devices once (the scheduler starts asynchronously)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if all(s is not None for s in self._latest) or self._failure is not None:
                    return
            time.sleep(0.002)
        self.close()
        raise DeviceLostError(f"haptic devices {self._names} sent no sample within {timeout_s:.1f} s")

    def _servo(self, _user_data: Any) -> int:
        hd, lib = self._hd, self._lib
        try:
            now = time.monotonic_ns()
            for i, handle in enumerate(self._ids):
                lib.hdMakeCurrentDevice(handle)
                hd.begin_frame(handle)
                transform = hd.get_transform()
                buttons = int(hd.get_buttons())
                if self._max_force_n is not None:
                    with self._lock:
                        force = self._force[i] if self._failure is None else np.zeros(3)
                    hd.set_force([float(v) for v in force])
                hd.end_frame(handle)
                errors = self._pop_errors()
                if errors:
                    raise RuntimeError(f"OpenHaptics error 0x{errors[0]:04x} on {self._names[i]!r}")
                position = np.array([transform[3][0], transform[3][1], transform[3][2]], dtype=float)
                with self._lock:
                    self._seq[i] += 1
                    sample = HapticSample(host_ns=now, seq=self._seq[i], position_mm=position, buttons=buttons)
                    self._latest[i] = sample
                    self._samples[i].append(sample)
            return self._continue
        except Exception as exc:  # noqa: BLE001 - the SDK thread must never see an exception
            with self._lock:
                self._failure = f"haptic servo loop failed: {type(exc).__name__}: {exc}"
                self._force = [np.zeros(3), np.zeros(3)]
            self._send_zero_forces()
            return self._done

    def _send_zero_forces(self) -> None:
        """A last frame with zero force on every device that still answers (the servo loop is about to stop)."""
        if self._max_force_n is None:
            return
        for handle in self._ids:
            try:
                self._lib.hdMakeCurrentDevice(handle)
                self._hd.begin_frame(handle)
                self._hd.set_force([0.0, 0.0, 0.0])
                self._hd.end_frame(handle)
            except Exception:  # noqa: BLE001, S112 - a device that is gone cannot be told anything
                continue
        self._pop_errors()

    def latest(self, i: int) -> HapticSample:
        with self._lock:
            sample, failure = self._latest[i], self._failure
        if failure is not None:
            raise DeviceLostError(f"haptic device {self._names[i]!r} lost: {failure}")
        if sample is None or time.monotonic_ns() - sample.host_ns > self._stale_ns:
            raise DeviceLostError(f"haptic device {self._names[i]!r} lost: no update for {self._stale_ns / 1e6:.0f} ms")
        return sample

    def drain(self, i: int) -> list[HapticSample]:
        """Every sample of device i since the last drain (native ~1 kHz rate)."""
        with self._lock:
            out = list(self._samples[i])
            self._samples[i].clear()
        return out

    def set_force(self, i: int, force_n: np.ndarray) -> np.ndarray:
        """Command device i's force (N, in the device frame); capped at ``max_force_n``. Returns what is sent."""
        if self._max_force_n is None:
            return np.zeros(3)
        f = np.nan_to_num(np.asarray(force_n, dtype=float)[:3], nan=0.0)
        norm = float(np.linalg.norm(f))
        if norm > self._max_force_n:
            f = f * (self._max_force_n / norm)
        with self._lock:
            self._force[i] = f if self._failure is None else np.zeros(3)
            return self._force[i].copy()

    def _close_ids(self) -> None:
        for handle in self._ids:
            self._hd.close_device(handle)
        self._ids = []

    def close(self) -> None:
        with self._lock:
            self._force = [np.zeros(3), np.zeros(3)]
        if self._max_force_n is not None:
            time.sleep(0.005)  # let a servo tick send the zero force before the scheduler stops
        self._hd.stop_scheduler()
        self._close_ids()


class TouchDevice:
    """One Touch of a ``TouchPair`` behind the ``HapticDevice`` interface."""

    def __init__(self, pair: TouchPair, index: int) -> None:
        self._pair = pair
        self._index = index
        self.name = pair._names[index]

    def read(self) -> HapticSample:
        return self._pair.latest(self._index)

    def drain(self) -> list[HapticSample]:
        return self._pair.drain(self._index)

    def set_force(self, force_n: np.ndarray) -> np.ndarray:
        return self._pair.set_force(self._index, force_n)

    def close(self) -> None:
        pass
