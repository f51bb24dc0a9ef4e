"""MP4 writing with PyAV, atomically: the file appears under its name only once it is complete."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from types import TracebackType

import av
import numpy as np

from magvla_data.scheduling import SchedulingGuard


class VideoWriter:
    """Encode RGB uint8 frames (H, W, 3) to an MP4 at ``path``; ``close()`` renames the finished file into place.

    Args:
        path: Output file (.mp4).
        fps: Frame rate.
        codec: An FFmpeg encoder available in PyAV (libx264 by default: fast, plays everywhere).
        crf: Constant rate factor (quality; lower is better).
        preset: Encoder speed preset (x264).
    """

    def __init__(self, path: Path, fps: float, codec: str = "libx264", crf: int = 23, preset: str = "veryfast"):
        self.path = Path(path)
        self._tmp = self.path.with_name(f".{self.path.name}.partial")
        self.fps = fps
        try:
            self._container = av.open(str(self._tmp), mode="w", format="mp4")
        except OSError as exc:  # name the user's path, not the temporary one
            raise OSError(exc.errno, exc.strerror or "cannot write", str(self.path)) from None
        stream = self._container.add_stream(codec, rate=round(fps))
        if not isinstance(stream, av.VideoStream):
            raise ValueError(f"{codec!r} is not a video encoder")
        self._stream: av.VideoStream = stream
        self._stream.pix_fmt = "yuv420p"
        if codec == "libx264":
            self._stream.options = {"crf": str(crf), "preset": preset}
        self._opened = False
        self._scheduling = SchedulingGuard()  # an encoder such as SVT-AV1, as root: magvla_data/scheduling.py
        self.frames = 0

    def write(self, frame_rgb: np.ndarray) -> None:
        if not self._opened:
            self._stream.height, self._stream.width = frame_rgb.shape[:2]
            self._opened = True
        vf = av.VideoFrame.from_ndarray(frame_rgb, format="rgb24")
        try:  # FFmpeg opens the file at the first packet
            for packet in self._stream.encode(vf):
                self._container.mux(packet)
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror or "cannot write", str(self.path)) from None
        if self.frames == 0:  # the codec opened at the first frame, and started its threads
            self._scheduling.restore()
        self.frames += 1

    def close(self) -> None:
        try:
            for packet in self._stream.encode():
                self._container.mux(packet)
            self._container.close()
            os.replace(self._tmp, self.path)
        except OSError as exc:
            self._tmp.unlink(missing_ok=True)
            raise OSError(exc.errno, exc.strerror or "cannot write", str(self.path)) from None

    def abort(self) -> None:
        """Drop the partial file."""
        try:
            self._container.close()
        finally:
            self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def quiet_ffmpeg() -> None:
    """Keep FFmpeg's and SVT-AV1's info chatter (x264 statistics, encoder banners) off the user's terminal.

    LeRobot restores FFmpeg's default log callback while encoding, which prints at INFO level; setting the level of
    the libavutil that PyAV bundles is what actually silences it.
    """
    import ctypes
    import glob

    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only
    libs = glob.glob(os.path.join(os.path.dirname(av.__file__), os.pardir, "av.libs", "libavutil*"))
    for path in libs[:1]:
        with contextlib.suppress(OSError):
            ctypes.CDLL(path).av_log_set_level(16)  # AV_LOG_ERROR
