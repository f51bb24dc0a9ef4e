"""A fake ``sensapex`` module at the SDK boundary: UMP singleton, devices, UMError, positions in um."""

from __future__ import annotations

import threading
import types

import numpy as np


class UMError(Exception):
    def __init__(self, msg: str, errno: int = -3, oserrno: int = 0) -> None:
        super().__init__(msg)
        self.errno = errno
        self.oserrno = oserrno


class FakeDevice:
    def __init__(self, dev_id: int, pos_um: tuple[float, ...]) -> None:
        self.dev_id = dev_id
        self.pos_um = np.array(pos_um, dtype=float)
        self.calls: list[tuple] = []
        self.lost = False
        self.lock = threading.Lock()

    def _check(self) -> None:
        if self.lost:
            raise UMError("Timeout", -3, 0)

    def get_pos(self, timeout=None):
        self._check()
        with self.lock:
            self.calls.append(("get_pos", timeout))
            return [float(v) for v in self.pos_um]

    def take_step(self, distance, speed, mode=0, max_acceleration=0):
        self._check()
        with self.lock:
            self.calls.append(("take_step", list(distance), speed, max_acceleration))
            self.pos_um[: len(distance)] += np.asarray(distance)  # the fake arrives at once

    def goto_pos(self, pos, speed, simultaneous=True, linear=False, max_acceleration=0, name=None):
        self._check()
        with self.lock:
            self.calls.append(("goto_pos", list(pos), speed, linear, max_acceleration))
            p = np.asarray(pos, dtype=float)
            self.pos_um[: len(p)] = np.where(np.isnan(p), self.pos_um[: len(p)], p)

    def stop(self, reason=None):
        self._check()
        with self.lock:
            self.calls.append(("stop",))

    def commands(self, kind: str) -> list[tuple]:
        with self.lock:
            return [c for c in self.calls if c[0] == kind]


class UMP:
    _single: UMP | None = None
    devices: dict[int, FakeDevice] = {}

    @classmethod
    def get_ump(cls, address=None, group=None, start_poller=True, handle_atexit=True) -> UMP:
        if cls._single is None:
            cls._single = cls()
            cls._single.address, cls._single.group = address, group
        return cls._single

    def list_devices(self, max_id: int = 50) -> list[int]:
        return sorted(d for d, dev in self.devices.items() if not dev.lost)

    def get_device(self, dev_id: int) -> FakeDevice:
        return self.devices[dev_id]


def make_module(devices: dict[int, tuple[float, ...]]) -> types.ModuleType:
    """A fresh ``sensapex`` module with the given devices (id -> position in um)."""
    module = types.ModuleType("sensapex")

    class _UMP(UMP):
        _single = None

    _UMP.devices = {i: FakeDevice(i, p) for i, p in devices.items()}
    module.UMP = _UMP  # type: ignore[attr-defined]
    module.UMError = UMError  # type: ignore[attr-defined]
    return module
