"""C-level stand-ins for the vendor libraries, so that CI runs the REAL Python SDK packages line for line.

``libHD.c`` stands in for OpenHaptics' ``libHD.so`` under the real ``pyOpenHaptics`` 1.0.1; ``libum.c`` for the
``libum.so`` inside the real ``sensapex`` 1.504.3 wheel (which would broadcast UDP to 169.254/16: tests never load
it). Each is compiled once (``cc``) into a cache folder keyed by its source, and loaded where the wrapper looks for
its library: ``libHD.so`` is preloaded under its soname before ``pyOpenHaptics`` is imported (its
``CDLL("libHD.so")`` then finds it), and ``sensapex.UMP._lib`` is set to the stand-in. The ``TouchStand`` and
``UmpStand`` classes drive the simulated devices (move them, press buttons, make one fail, read what was sent).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


class StubBuildError(RuntimeError):
    """The C compiler is missing or failed."""


def build(name: str) -> Path:
    """``lib<name>.so`` compiled from ``<name>.c`` (cached by the hash of the sources and the headers beside them)."""
    source = HERE / f"{name}.c"
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in [source, *sorted(HERE.glob("*.h"))])).hexdigest()[:16]
    out = Path(tempfile.gettempdir()) / f"magvla-stubs-{digest}" / f"{name}.so"
    if out.is_file():
        return out
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise StubBuildError("no C compiler (cc) to build the SDK stand-ins: apt-get install gcc")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(f".{os.getpid()}.tmp")
    cmd = [cc, "-shared", "-fPIC", "-O1", "-pthread", f"-Wl,-soname,{name}.so", "-o", str(tmp), str(source), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise StubBuildError(f"building {source.name} failed: {done.stderr.strip()}")
    os.replace(tmp, out)
    return out


# -- Geomagic Touch (OpenHaptics) ------------------------------------------------------------------------------
_HD: ctypes.CDLL | None = None


def load_libhd() -> ctypes.CDLL:
    """The stand-in libHD, loaded globally under its soname (before the real pyOpenHaptics is imported)."""
    global _HD
    if _HD is None:
        _HD = ctypes.CDLL(str(build("libHD")), mode=ctypes.RTLD_GLOBAL)
        _HD.stub_add_device.argtypes = [ctypes.c_char_p]
        _HD.stub_set_state.argtypes = [ctypes.c_int, ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_int]
        _HD.stub_rendered_force.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_double)]
        _HD.stub_frames.restype = ctypes.c_ulong
        _HD.stub_share.argtypes = [ctypes.c_char_p]
    return _HD


class TouchStand:
    """Simulated Touch devices behind the stand-in libHD (the real ``pyOpenHaptics`` on top)."""

    def __init__(self, names: list[str]) -> None:
        self.lib = load_libhd()
        self.lib.stub_reset()
        self.index = {name: self.lib.stub_add_device(name.encode()) for name in names}
        self.positions = {name: [0.0, 0.0, 0.0] for name in names}
        self.buttons = {name: 0 for name in names}
        import pyOpenHaptics.hd  # noqa: F401 - the real wrapper, over the stand-in

    def set(self, name: str, position_mm: list[float], buttons: int = 0) -> None:
        """The stylus of ``name`` is at ``position_mm`` (device frame) with ``buttons`` (bitmask) held."""
        self.positions[name], self.buttons[name] = [float(v) for v in position_mm], int(buttons)
        x, y, z = self.positions[name]
        self.lib.stub_set_state(self.index[name], x, y, z, self.buttons[name])

    def press(self, name: str, mask: int) -> None:
        self.set(name, self.positions[name], self.buttons[name] | mask)

    def release(self, name: str, mask: int) -> None:
        self.set(name, self.positions[name], self.buttons[name] & ~mask)

    def fail(self, name: str, failing: bool = True) -> None:
        """The device stops answering (a pulled cable): its frames fail with HD_COMM_ERROR."""
        self.lib.stub_set_failing(self.index[name], int(failing))

    def frames(self, name: str) -> int:
        return int(self.lib.stub_frames(self.index[name]))

    def wait_frames(self, n: int = 2, timeout_s: float = 10.0) -> None:
        """Wait until every device's servo has run ``n`` more frames: what was ``set`` before has been read (and
        a force sent has been rendered). The servo is a Python callback, which a loaded machine can starve for far
        longer than a fixed sleep; AssertionError after ``timeout_s``."""
        import time

        start = {name: self.frames(name) for name in self.index}
        deadline = time.monotonic() + timeout_s
        while any(self.frames(name) < start[name] + n for name in self.index):
            if time.monotonic() > deadline:
                raise AssertionError(f"the Touch stand-in's servo ran no {n} frames in {timeout_s:g} s")
            time.sleep(0.002)

    def rendered_force(self, name: str) -> np.ndarray:
        out = (ctypes.c_double * 3)()
        self.lib.stub_rendered_force(self.index[name], out)
        return np.array(out[:], dtype=float)

    def force_enabled(self, name: str) -> bool:
        return bool(self.lib.stub_force_enabled(self.index[name]))

    def is_open(self, name: str) -> bool:
        return bool(self.lib.stub_is_open(self.index[name]))

    def scheduler_running(self) -> bool:
        return bool(self.lib.stub_scheduler_running())

    def stop_scheduler(self) -> None:
        self.lib.hdStopScheduler()

    def close(self) -> None:
        self.lib.stub_reset()


# -- Sensapex uMp (libum) ----------------------------------------------------------------------------------------
_UM: ctypes.CDLL | None = None
_KINDS = {1: "take_step", 2: "goto_pos", 3: "stop", 4: "get_pos"}


def load_libum() -> ctypes.CDLL:
    global _UM
    if _UM is None:
        _UM = ctypes.CDLL(str(build("libum")))
        _UM.stub_um_add_device.argtypes = [ctypes.c_int, ctypes.c_float, ctypes.c_float, ctypes.c_float, ctypes.c_int]
        _UM.stub_um_position.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_double)]
        _UM.stub_um_command.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_double)]
        _UM.stub_um_set_follow.argtypes = [ctypes.c_int, ctypes.c_int]
        _UM.stub_um_set_position.argtypes = [ctypes.c_int, ctypes.c_double, ctypes.c_double, ctypes.c_double]
        _UM.stub_um_motion.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_double)]
        _UM.stub_um_share.argtypes = [ctypes.c_char_p]
    return _UM


class UmpDevice:
    """One simulated uMp: where it is, what it was sent, and a cable to pull (``lost``)."""

    def __init__(self, stand: UmpStand, dev_id: int) -> None:
        self._stand, self.dev_id = stand, dev_id
        self._lost = False

    @property
    def lost(self) -> bool:
        return self._lost

    @lost.setter
    def lost(self, value: bool) -> None:
        self._lost = bool(value)
        self._stand.lib.stub_um_set_unreachable(self.dev_id, int(value))

    def follow(self, on: bool = True) -> None:
        """Moves only set the target and speed (``motion``); ``set_position`` moves the device (the simulator)."""
        self._stand.lib.stub_um_set_follow(self.dev_id, int(on))

    def set_position(self, pos_um: np.ndarray) -> None:
        x, y, z = (float(v) for v in pos_um[:3])
        self._stand.lib.stub_um_set_position(self.dev_id, x, y, z)

    def motion(self) -> tuple[np.ndarray, float, int]:
        """The last move (follow mode): target (4,) um, speed um/s, and how many stops were sent."""
        out = (ctypes.c_double * 6)()
        self._stand.lib.stub_um_motion(self.dev_id, out)
        return np.array(out[:4], dtype=float), float(out[4]), int(out[5])

    @property
    def pos_um(self) -> np.ndarray:
        out = (ctypes.c_double * 4)()
        self._stand.lib.stub_um_position(self.dev_id, out)
        return np.array(out[:], dtype=float)

    def commands(self, kind: str | tuple[str, ...]) -> list[tuple]:
        """What the wrapper sent, oldest first: ("take_step", [dx, dy, dz, dw] um, speed um/s, acceleration),
        ("goto_pos", [x, y, z, w] um, speed um/s, acceleration), ("stop",) and ("get_pos", timeout_ms).

        ``speed`` is the norm of the per-axis speeds the wrapper computed from the one speed it was given."""
        out = []
        lib = self._stand.lib
        dev, values = ctypes.c_int(), (ctypes.c_double * 10)()
        for i in range(lib.stub_um_command_count()):
            name = _KINDS.get(lib.stub_um_command(i, ctypes.byref(dev), values))
            if dev.value != self.dev_id or name not in ((kind,) if isinstance(kind, str) else kind):
                continue
            v = list(values)
            if name in ("take_step", "goto_pos"):
                speeds = np.nan_to_num(np.asarray(v[4:8]), nan=0.0)
                out.append((name, v[:4], float(np.linalg.norm(speeds)), int(v[9])))
            elif name == "get_pos":
                out.append((name, int(v[0])))
            else:
                out.append((name,))
        return out

    def targets_um(self, start_um: np.ndarray) -> np.ndarray:
        """(n, 3) where each move sent the device, from ``start_um``: a goto sets the target (NaN: an axis left
        alone), a step adds to it (the stand-in's follow semantics)."""
        target, out = np.asarray(start_um, dtype=float)[:3].copy(), []
        for name, values, *_ in self.commands(("goto_pos", "take_step")):
            v = np.asarray(values[:3], dtype=float)
            target = np.where(np.isnan(v), target, v) if name == "goto_pos" else target + np.nan_to_num(v)
            out.append(target.copy())
        return np.array(out).reshape(-1, 3)


class UmpStand:
    """Simulated uMp devices behind the stand-in libum, with the real ``sensapex`` wrapper on top."""

    def __init__(self, devices: dict[int, tuple[float, float, float]], axes: int = 3) -> None:
        import sensapex

        self.lib = load_libum()
        self.lib.stub_um_reset()
        for dev_id, (x, y, z) in devices.items():
            self.lib.stub_um_add_device(dev_id, x, y, z, axes)
        self.sensapex = sensapex
        self.close_ump()
        sensapex.UMP._lib = self.lib
        self.devices = {dev_id: UmpDevice(self, dev_id) for dev_id in devices}

    def close_ump(self) -> None:
        """Close the wrapper's process-wide singleton (its poller thread), as a new process would start."""
        single = self.sensapex.UMP._single
        if single is not None and single.h is not None:
            single.close()  # stops and joins its poller thread
        self.sensapex.UMP._single = None

    def close(self) -> None:
        self.close_ump()
        self.sensapex.UMP._lib = self.lib  # never back to the real libum (it broadcasts on the network)
        self.lib.stub_um_reset()


# -- shared with a magvla process ---------------------------------------------------------------------------------
def share_with_children(um_file: Path | None, hd_file: Path | None) -> dict[str, str]:
    """Put the stand-ins' device tables in files that a magvla process started with the returned environment maps
    too (its own copies of the stand-ins, loaded where the real SDK packages look: ``$MAGVLA_LIBUM`` and libHD.so on
    ``LD_LIBRARY_PATH``); None: back to this process's own tables. Call before making the stands."""
    load_libum().stub_um_share(str(um_file).encode() if um_file is not None else None)
    load_libhd().stub_share(str(hd_file).encode() if hd_file is not None else None)
    if um_file is None or hd_file is None:
        return {}
    return {
        "MAGVLA_LIBUM": str(build("libum")),
        "MAGVLA_UM_SHM": str(um_file),
        "MAGVLA_HD_SHM": str(hd_file),
        "LD_LIBRARY_PATH": str(build("libHD").parent),
    }
