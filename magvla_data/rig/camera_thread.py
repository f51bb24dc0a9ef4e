"""The camera read on its own thread, for every loop that runs on the wall clock (recording on the lab rig, a
rollout on it, a takeover): each frame goes to ``on_frame`` as it arrives (the recorder's sink, a live view) and
is kept as the newest (what a policy observes). A lost camera, or an ``on_frame`` that fails (a full disk), is
kept and raised in the loop's thread by ``check`` / ``latest``.

    with CameraThread(rig.camera, on_frame=sink.frame) as camera:
        while ...:
            camera.check()              # DeviceLostError / the sink's error, in the loop's thread
            frame = camera.latest()     # the newest frame (waits for the first)

On a simulated clock (``stepped``) there is no thread: ``check`` reads the frames whose time has come (the
camera's ``due``) in the loop's thread, so the loop runs deterministically in simulated time.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from types import TracebackType

from magvla_data.rig.interfaces import Camera, CameraFrame, DeviceLostError


class CameraThread:
    """Reads ``camera`` on a daemon thread from ``start`` (or ``with``) to ``close``.

    Args:
        camera: The microscope (``Camera``: ``read`` blocks until the next frame).
        on_frame: Called with every frame on the camera's thread (None: frames are only kept as the newest).
        stepped: No thread: ``check`` reads each frame that is due (a camera with ``due()``, on a simulated clock).
    """

    def __init__(
        self, camera: Camera, on_frame: Callable[[CameraFrame], None] | None = None, stepped: bool = False
    ) -> None:
        if stepped and not callable(getattr(camera, "due", None)):
            raise TypeError(f"camera {camera.name!r} has no due(): it cannot be read on a simulated clock")
        self.camera, self.on_frame, self.stepped = camera, on_frame, stepped
        self.frames = 0
        self._newest: CameraFrame | None = None
        self._ready = threading.Condition()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="magvla-camera", daemon=True)

    def start(self) -> CameraThread:
        if not self.stepped:
            self._thread.start()
        return self

    def __enter__(self) -> CameraThread:
        return self.start()

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.camera.read()
                if self._stop.is_set():
                    return
                if self.on_frame is not None:
                    self.on_frame(frame)
            except BaseException as exc:  # noqa: BLE001 - raised in the loop's thread by check / latest
                with self._ready:
                    self._error = exc
                    self._ready.notify_all()
                return
            with self._ready:
                self._newest = frame
                self.frames += 1
                self._ready.notify_all()

    def check(self) -> None:
        """Raise what stopped the camera thread (DeviceLostError, or the error ``on_frame`` raised); stepped, read
        the frames that are due first."""
        if self.stepped:
            while self.camera.due():  # type: ignore[attr-defined]  # checked in __init__
                frame = self.camera.read()
                if self.on_frame is not None:
                    self.on_frame(frame)
                self._newest = frame
                self.frames += 1
        if self._error is not None:
            raise self._error

    def latest(self, timeout_s: float = 2.0) -> CameraFrame:
        """The newest frame (waits up to ``timeout_s`` for the first; stepped, the frames due now); DeviceLostError
        when there is none."""
        if not self.stepped:
            with self._ready:
                self._ready.wait_for(lambda: self._newest is not None or self._error is not None, timeout=timeout_s)
        self.check()
        if self._newest is None:
            raise DeviceLostError(f"camera {self.camera.name!r}: no frame in {timeout_s:g} s")
        return self._newest

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the thread (idempotent; a read in progress finishes first, up to ``timeout_s``)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout_s)
