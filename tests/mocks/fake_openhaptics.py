"""A fake ``pyOpenHaptics`` (``hd`` + ``hd_define``) at the SDK boundary, with a 1 kHz scheduler thread."""

from __future__ import annotations

import ctypes
import threading
import types

HD_BAD_HANDLE = 0x0104


class FakeHD:
    """State behind the fake module: named devices with a settable position (mm) and buttons."""

    def __init__(self, names: list[str]) -> None:
        self.handles = {name: i + 1 for i, name in enumerate(names)}
        self.position = {h: [0.0, 0.0, 0.0] for h in self.handles.values()}
        self.buttons = {h: 0 for h in self.handles.values()}
        self.current = 0
        self.frames: list[tuple[str, int]] = []
        self.callback = None
        self.fail = False
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def set(self, name: str, position_mm: list[float], buttons: int) -> None:
        handle = self.handles[name]
        self.position[handle] = list(position_mm)
        self.buttons[handle] = buttons

    # -- the hd module's functions --
    def init_device(self, name: str) -> int:
        return self.handles.get(name, HD_BAD_HANDLE)

    def make_current_device(self, handle: int) -> None:
        self.current = handle

    def begin_frame(self, handle: int) -> None:
        self.frames.append(("begin", handle))

    def end_frame(self, handle: int) -> None:
        self.frames.append(("end", handle))
        del self.frames[:-64]

    def get_transform(self):
        if self.fail:
            raise KeyError(0x0201)  # what pyOpenHaptics does with an unknown error code
        m = ((ctypes.c_double * 4) * 4)()
        m[3][0], m[3][1], m[3][2] = self.position[self.current]
        return m

    def get_buttons(self) -> int:
        return self.buttons[self.current]

    def start_scheduler(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def stop_scheduler(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()

    def close_device(self, handle: int) -> None:
        pass

    def schedule_async(self, callback, user_data, priority) -> None:
        self.callback = callback

    def _run(self) -> None:
        while not self._stop.wait(0.001):
            if self.callback is not None and self.callback(None) == 0:  # HD_CALLBACK_DONE
                self.callback = None


def make_modules(names: list[str]) -> tuple[FakeHD, dict[str, types.ModuleType]]:
    """The fake state and the modules to put in ``sys.modules``."""
    fake = FakeHD(names)
    hd = types.ModuleType("pyOpenHaptics.hd")
    for fn in (
        "init_device",
        "make_current_device",
        "begin_frame",
        "end_frame",
        "get_transform",
        "get_buttons",
        "start_scheduler",
        "stop_scheduler",
        "close_device",
    ):
        setattr(hd, fn, getattr(fake, fn))
    hd._lib_hd = types.SimpleNamespace(hdScheduleAsynchronous=fake.schedule_async)  # type: ignore[attr-defined]
    define = types.ModuleType("pyOpenHaptics.hd_define")
    define.HD_BAD_HANDLE = HD_BAD_HANDLE  # type: ignore[attr-defined]
    define.HDCallbackCode = ctypes.c_uint  # type: ignore[attr-defined]
    define.HD_CALLBACK_DONE = 0  # type: ignore[attr-defined]
    define.HD_CALLBACK_CONTINUE = 1  # type: ignore[attr-defined]
    define.HD_MAX_SCHEDULER_PRIORITY = (1 << 16) - 1  # type: ignore[attr-defined]
    package = types.ModuleType("pyOpenHaptics")
    package.hd, package.hd_define = hd, define  # type: ignore[attr-defined]
    return fake, {"pyOpenHaptics": package, "pyOpenHaptics.hd": hd, "pyOpenHaptics.hd_define": define}
