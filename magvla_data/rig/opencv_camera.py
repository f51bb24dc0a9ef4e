"""The microscope camera through OpenCV / V4L2.

``VideoCapture(source, cv2.CAP_V4L2)`` with FOURCC, 1280x960 and 30 Hz requested and then checked (a camera that
silently falls back to another mode is an error, not a surprise in the dataset). ``CAP_PROP_POS_MSEC`` is the
kernel buffer timestamp on CLOCK_MONOTONIC, the same clock as ``time.monotonic_ns()``: it becomes
``device_time_s``. OpenCV has no frame counter, so ``seq`` counts frames received and drops are found in the
timestamp gaps: a gap of more than 1.5 frame periods counts the frames it is missing (``dropped_frames``). A read
that fails for ``lost_after_s`` raises DeviceLostError. The capture backend is selectable (``CameraConfig.backend``):
"ffmpeg" plays a video file through the same code path (tests use a generated one; labs can replay a recording).
"""

from __future__ import annotations

import contextlib
import time

import cv2

from magvla_data.rig.config import CameraConfig
from magvla_data.rig.interfaces import CameraFrame, DeviceLostError


class OpenCVCamera:
    """A V4L2 camera behind the ``Camera`` interface (RGB frames)."""

    def __init__(self, config: CameraConfig, name: str = "microscope", lost_after_s: float = 2.0) -> None:
        self.name = name
        self.fps = float(config.fps)
        self.config = config
        source = config.source
        if isinstance(source, str) and source.isdigit():
            source = int(source)
        api = {"v4l2": cv2.CAP_V4L2, "ffmpeg": cv2.CAP_FFMPEG, "any": cv2.CAP_ANY}[config.backend]
        with contextlib.suppress(AttributeError):  # OpenCV's own WARN lines; this driver says what is wrong
            cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        self._cap = cv2.VideoCapture(source, api)
        if not self._cap.isOpened():
            raise DeviceLostError(
                f"camera {source!r} could not be opened (is it connected? try v4l2-ctl --list-devices)"
            )
        self._cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*config.fourcc))
        self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, config.width)
        self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, config.height)
        self._cap.set(cv2.CAP_PROP_FPS, config.fps)
        got = (int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        if got != (config.width, config.height):
            self._cap.release()
            raise DeviceLostError(
                f"camera {source!r} gives {got[0]}x{got[1]}, not {config.width}x{config.height} "
                f"(check the FOURCC {config.fourcc!r} and the modes of v4l2-ctl --list-formats-ext)"
            )
        self._seq = 0
        self.dropped_frames = 0
        self._last_device_s: float | None = None
        self._lost_after_ns = int(lost_after_s * 1e9)
        self._last_ok_ns = time.monotonic_ns()

    def read(self) -> CameraFrame:
        while True:
            ok, bgr = self._cap.read()
            now = time.monotonic_ns()
            if ok and bgr is not None:
                break
            if now - self._last_ok_ns > self._lost_after_ns:
                raise DeviceLostError(f"camera {self.name!r} lost: no frame for {self._lost_after_ns / 1e9:.1f} s")
            time.sleep(0.005)
        self._last_ok_ns = now
        self._seq += 1
        stamp_ms = float(self._cap.get(cv2.CAP_PROP_POS_MSEC))
        device_time_s = stamp_ms / 1e3 if stamp_ms > 0 else None  # 0: the backend gives no timestamp
        if device_time_s is not None:
            if self._last_device_s is not None:
                gap_frames = (device_time_s - self._last_device_s) * self.fps
                if gap_frames > 1.5:
                    self.dropped_frames += round(gap_frames) - 1
            self._last_device_s = device_time_s
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return CameraFrame(host_ns=now, seq=self._seq, image=rgb, device_time_s=device_time_s)

    def close(self) -> None:
        self._cap.release()
