"""The build's video encoding: ``encode_episode`` (one episode's RGB frames -> an MP4) and ``EncodeAhead``.

LeRobot's ``StreamingVideoEncoder`` hands every RGB frame to PIL and lets FFmpeg's swscale convert it to yuv420p
inside the encoder thread, a large share of a build's time. OpenCV's ``COLOR_RGB2YUV_I420`` does the same
conversion (BT.601, limited range, 4:2:0: what swscale does and what a decoder assumes for an untagged stream)
several times faster (docs/benchmarks.md, "Dataset build"). Everything else is LeRobot's: the encoder options and
the per-channel image statistics, LeRobot's ``RunningQuantileStats`` on the same downsampled frames (computed by
``lerobot_compat.PixelQuantileStats``: the same numbers, from counts of each channel's 256 levels). For an episode
whose length is known (the build's, ``EncodeAhead``), the statistics take the frames LeRobot's default path
samples for them (``sample_indices``: 100 of an episode of up to ~500 frames) instead of all of them. The test in
tests/dataset/test_build.py checks the decoded frames against the source JPEGs.

The build does not feed frames through ``add_frame``: ``EncodeAhead`` encodes whole episodes on worker threads,
two at a time and ahead of LeRobot's bookkeeping, and the encoder that ``lerobot_compat`` puts into LeRobot's
writer hands each finished video to ``save_episode``. LeRobot's encoder takes one episode at a time, and while
``save_episode`` wrote an episode's Parquet, waited for the encoder to drain and appended the video to the chunk
file, no next episode was being encoded. Only public LeRobot names are used here.
"""

from __future__ import annotations

import contextlib
import os
import queue
import shutil
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import cv2
import numpy as np
from lerobot.datasets.compute_stats import auto_downsample_height_width, sample_indices

from magvla_data.scheduling import ordinary_scheduling


class _ImageStats:
    """LeRobot's per-channel image statistics of one episode (``RunningQuantileStats`` over its frames, downsampled
    as LeRobot does, in frame order), updated on a thread of their own so that they overlap the encoder instead of
    adding to its time.

    ``frames``: the episode's length when known: then only LeRobot's sample of it (``sample_indices(frames)``, the
    frames its default, non-streaming path computes image statistics from) is used, a third of a 270-frame
    episode; every frame otherwise.
    """

    def __init__(self, frames: int | None = None) -> None:
        from magvla_data.dataset.lerobot_compat import PixelQuantileStats  # (lerobot_compat imports this module)

        self._stats = PixelQuantileStats()
        self._expected = frames
        self._take = set(sample_indices(frames)) if frames else None
        self._given = 0
        self._frames: queue.Queue[np.ndarray | None] = queue.Queue(maxsize=256)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="magvla-image-stats", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (pixels := self._frames.get()) is not None:
            if self._error is None:
                try:
                    self._stats.update(pixels)
                except BaseException as exc:  # raised again by result()
                    self._error = exc

    def add(self, rgb: np.ndarray) -> None:
        """One RGB frame (H, W, 3), in order (its downsampled pixels are queued: ~58 kB for 1280x960)."""
        index, self._given = self._given, self._given + 1
        if self._take is not None and index not in self._take:
            return
        small = auto_downsample_height_width(rgb.transpose(2, 0, 1))
        self._frames.put(small.transpose(1, 2, 0).reshape(-1, small.shape[0]))

    def close(self) -> None:
        """Stop the thread (after the frames given so far)."""
        if self._thread.is_alive():
            self._frames.put(None)
            self._thread.join()

    def result(self) -> dict[str, np.ndarray]:
        """The statistics of every frame given (``RunningQuantileStats.get_statistics``)."""
        self.close()
        if self._error is not None:
            raise self._error
        if self._expected is not None and self._given != self._expected:
            raise RuntimeError(f"the episode was announced with {self._expected} frames but has {self._given}")
        return self._stats.get_statistics()


def encode_episode(
    frames: Iterable[np.ndarray],
    path: Path,
    fps: int,
    rgb_encoder: Any,
    threads: int | None,
    episode_frames: int | None = None,
) -> tuple[int, dict[str, np.ndarray] | None]:
    """RGB frames (H, W, 3), in order -> I420 (OpenCV) -> the codec (``rgb_encoder``, LeRobot's encoder config;
    ``threads``: the codec's threads, None for its default) -> an MP4 at ``path``.

    Returns the number of frames and their image statistics (``_ImageStats``; None for fewer than two frames, as
    LeRobot). ``episode_frames``: the episode's length when known (its statistics then take LeRobot's sample).
    The codec's threads and this one stay on ordinary scheduling (SVT-AV1 run as root would make them
    real-time: ``magvla_data.scheduling``).
    """
    container: Any = None
    stream: Any = None
    stats = _ImageStats(episode_frames)
    count = 0
    with ordinary_scheduling() as scheduling:
        try:
            for rgb in frames:
                if container is None:
                    height, width = rgb.shape[:2]
                    Path(path).parent.mkdir(parents=True, exist_ok=True)
                    container = av.open(str(path), "w")
                    options = rgb_encoder.get_codec_options(threads, as_strings=True)
                    stream = container.add_stream(rgb_encoder.vcodec, fps, options=options)
                    stream.pix_fmt, stream.width, stream.height = "yuv420p", width, height
                    stream.time_base = Fraction(1, fps)
                yuv: np.ndarray[Any, np.dtype[np.uint8]] = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)  # type: ignore[assignment]
                frame = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
                frame.pts, frame.time_base = count, Fraction(1, fps)
                for packet in stream.encode(frame):
                    container.mux(packet)
                if count == 0:  # the codec opened at its first frame, and started its threads
                    scheduling.restore()
                stats.add(rgb)
                count += 1
            if stream is not None:
                for packet in stream.encode():
                    container.mux(packet)
            if container is not None:
                container.close()
                container = None
            return count, stats.result() if count >= 2 else None
        finally:
            stats.close()
            if container is not None:  # stopped or failed midway: the end of stream still goes to the codec
                with contextlib.suppress(Exception):  # (SVT-AV1 prints an error to the terminal without one)
                    for _ in stream.encode():
                        pass
                with contextlib.suppress(Exception):
                    container.close()


@dataclass(frozen=True)
class EncodedEpisode:
    """One episode's video, encoded ahead (``EncodeAhead``)."""

    path: Path  # the MP4, alone in a temporary folder (LeRobot's writer moves it and removes the folder)
    frames: int
    stats: dict[str, np.ndarray] | None  # the image statistics (``encode_episode``)


class _Stopped(Exception):
    """An encoding stopped by ``EncodeAhead.close`` before its end."""


class EncodeAhead:
    """Episodes' videos encoded on worker threads, in the order submitted, ``workers`` at a time.

    The codec, the colour conversion and the statistics are ``encode_episode``'s, so an episode encoded here is the
    one LeRobot's streaming path (above) makes, byte for byte (tests/dataset/test_encoder.py). ``workers``:
    encoders at once (default 2, one on a single core). ``threads``: the codec's threads per encoder (default: the
    cores shared out among the encoders, so one each on 2 cores: SVT-AV1 with one thread spends less CPU a frame
    than with its default of one per core, for the same bitstream; docs/benchmarks.md). The
    temporary MP4s go under ``temp_dir``. Closing stops the encodings still running at their next frame (each
    codec still gets its end of stream) and drops those not started.
    """

    def __init__(
        self, fps: int, rgb_encoder: Any, temp_dir: Path, workers: int | None = None, threads: int | None = None
    ) -> None:
        cores = os.cpu_count() or 1
        self.workers = workers or min(2, cores)
        self.fps, self.rgb_encoder = fps, rgb_encoder
        self.threads = threads or max(1, cores // self.workers)
        self.temp_dir = Path(temp_dir)
        self._stop = threading.Event()
        self._pool = ThreadPoolExecutor(self.workers, thread_name_prefix="magvla-encode")

    def submit(self, frames: Callable[[], Iterable[np.ndarray]], n: int) -> Future[EncodedEpisode]:
        """Encode the ``n`` RGB frames that ``frames()`` yields (called on the worker: decode there)."""
        return self._pool.submit(self._encode, frames, n)

    def _encode(self, frames: Callable[[], Iterable[np.ndarray]], n: int) -> EncodedEpisode:
        self.temp_dir.mkdir(parents=True, exist_ok=True)
        folder = Path(tempfile.mkdtemp(dir=self.temp_dir))

        def until_stopped() -> Iterator[np.ndarray]:
            for rgb in frames():
                if self._stop.is_set():
                    raise _Stopped
                yield rgb

        try:
            path = folder / "episode.mp4"
            count, stats = encode_episode(until_stopped(), path, self.fps, self.rgb_encoder, self.threads, n)
        except BaseException:
            shutil.rmtree(folder, ignore_errors=True)
            raise
        return EncodedEpisode(path, count, stats)

    def close(self) -> None:
        self._stop.set()
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> EncodeAhead:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
