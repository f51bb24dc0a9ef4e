"""The build's video encoder: LeRobot's streaming encoder with the colour conversion done by OpenCV.

LeRobot's ``StreamingVideoEncoder`` hands every RGB frame to PIL and lets FFmpeg's swscale convert it to yuv420p
inside the encoder thread, a large share of a build's time. OpenCV's ``COLOR_RGB2YUV_I420`` does the same
conversion (BT.601, limited range, 4:2:0: what swscale does and what a decoder assumes for an untagged stream)
several times faster (docs/benchmarks.md, "Dataset build"). Everything else is LeRobot's: the queue protocol, the
per-episode temporary MP4 that ``save_episode`` files into the dataset, the encoder options, and the
per-channel image statistics, computed with LeRobot's own ``RunningQuantileStats`` on the same downsampled frames.
For an episode whose length is known (the build's, ``EncodeAhead``), the statistics take the frames LeRobot's
default path samples for them (``sample_indices``: 100 of an episode of up to ~500 frames) instead of all of them.
The test in tests/dataset/test_build.py checks the decoded frames against the source JPEGs.

The build does not feed frames through ``add_frame``: ``EncodeAhead`` encodes whole episodes on worker threads,
two at a time and ahead of LeRobot's bookkeeping, and ``Yuv420StreamingEncoder`` hands each finished video to
``save_episode`` (``encoded``). LeRobot's encoder takes one episode at a time, and while ``save_episode`` wrote
an episode's Parquet, waited for the encoder to drain and appended the video to the chunk file, no next episode
was being encoded.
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
from lerobot.datasets.compute_stats import RunningQuantileStats, auto_downsample_height_width, sample_indices
from lerobot.datasets.video_utils import StreamingVideoEncoder, _CameraEncoderThread


class _ImageStats:
    """LeRobot's per-channel image statistics of one episode (``RunningQuantileStats`` over its frames, downsampled
    as LeRobot does, in frame order), updated on a thread of their own so that they overlap the encoder instead of
    adding to its time.

    ``frames``: the episode's length when known: then only LeRobot's sample of it (``sample_indices(frames)``, the
    frames its default, non-streaming path computes image statistics from) is used, a third of a 270-frame
    episode; every frame otherwise.
    """

    def __init__(self, frames: int | None = None) -> None:
        self._stats = RunningQuantileStats()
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
    """
    container: Any = None
    stream: Any = None
    stats = _ImageStats(episode_frames)
    count = 0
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
        if container is not None:  # stopped or failed midway: the end of stream still goes to the codec (SVT-AV1
            with contextlib.suppress(Exception):  # prints an error to the terminal when it does not get one)
                for _ in stream.encode():
                    pass
            with contextlib.suppress(Exception):
                container.close()


class _Yuv420EncoderThread(_CameraEncoderThread):
    """One episode of one camera: RGB frames from the queue -> ``encode_episode`` -> MP4."""

    def _queued(self) -> Iterator[np.ndarray]:
        while True:
            try:
                rgb = self.frame_queue.get(timeout=1)
            except queue.Empty:
                if self.stop_event.is_set():
                    return
                continue
            if rgb is None:  # the sentinel: flush and close
                return
            yield rgb

    def run(self) -> None:
        try:
            _, stats = encode_episode(
                self._queued(), self.video_path, self.fps, self.video_encoder, self.encoder_threads
            )
            self.result_queue.put(("ok", stats))
        except Exception as exc:  # reported to the builder through finish_episode / feed_frame, as LeRobot does
            self.result_queue.put(("error", f"{type(exc).__name__}: {exc}"))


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


class Yuv420StreamingEncoder(StreamingVideoEncoder):
    """``StreamingVideoEncoder`` whose per-camera threads convert with OpenCV (RGB cameras only).

    ``encoded``: set before an episode's first frame to the future of its video from ``EncodeAhead`` (one camera):
    that episode's ``feed_frame`` calls are counted, not encoded (the frames they carry are not read), and
    ``finish_episode`` hands ``save_episode`` the finished video, refusing one whose frame count differs from the
    frames fed. Used by one episode, then cleared.
    """

    encoded: Future[EncodedEpisode] | None = None
    _ahead: Future[EncodedEpisode] | None = None
    _ahead_key = ""
    _fed = 0

    def start_episode(self, video_keys: list[str], temp_dir: Path, depth_video_keys: list[str] | None = None) -> None:
        if depth_video_keys:
            raise ValueError("the build's encoder takes RGB cameras only")
        if self._rgb_encoder.pix_fmt != "yuv420p":
            raise ValueError(f"the build's encoder writes yuv420p, not {self._rgb_encoder.pix_fmt}")
        if self._episode_active:  # type: ignore[has-type]  # LeRobot's attribute, untyped there
            self.cancel_episode()
        self._dropped_frames.clear()
        if self.encoded is not None:
            if len(video_keys) != 1:
                raise ValueError(f"an episode encoded ahead has one camera, this dataset has {len(video_keys)}")
            self._ahead, self._ahead_key, self._fed, self.encoded = self.encoded, video_keys[0], 0, None
            self._episode_active = True
            return
        for key in video_keys:
            frames: queue.Queue[np.ndarray | None] = queue.Queue(maxsize=self.queue_maxsize)
            results: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=1)
            stop = threading.Event()
            path = Path(tempfile.mkdtemp(dir=temp_dir)) / f"{key.replace('/', '_')}_streaming.mp4"
            thread = _Yuv420EncoderThread(
                path, self.fps, self._rgb_encoder, frames, results, stop, self._encoder_threads
            )
            thread.start()
            self._frame_queues[key], self._result_queues[key] = frames, results
            self._threads[key], self._stop_events[key], self._video_paths[key] = thread, stop, path
        self._episode_active = True

    def feed_frame(self, video_key: str, image: np.ndarray) -> None:
        if self._ahead is None:
            return super().feed_frame(video_key, image)
        if video_key != self._ahead_key:
            raise RuntimeError(f"no camera {video_key!r} in this episode (it has {self._ahead_key!r})")
        self._fed += 1

    def finish_episode(self) -> dict[str, tuple[Path, dict | None]]:
        if self._ahead is None:
            return super().finish_episode()
        future, self._ahead = self._ahead, None
        self._episode_active = False
        episode = future.result()
        if episode.frames != self._fed:
            shutil.rmtree(episode.path.parent, ignore_errors=True)
            raise RuntimeError(f"the video encoded ahead has {episode.frames} frames, the episode {self._fed}")
        return {self._ahead_key: (episode.path, episode.stats)}

    def cancel_episode(self) -> None:
        if self._ahead is None:
            return super().cancel_episode()
        future, self._ahead = self._ahead, None
        self._episode_active = False
        if not future.cancel():  # running or done: its video, once there, is not used (no wait here)
            future.add_done_callback(_discard)


def _discard(future: Future[EncodedEpisode]) -> None:
    if not future.cancelled() and future.exception() is None:
        shutil.rmtree(future.result().path.parent, ignore_errors=True)


def install(dataset: Any) -> None:
    """Replace a freshly created ``LeRobotDataset``'s streaming encoder with ``Yuv420StreamingEncoder``."""
    writer: Any = getattr(dataset, "writer", None)
    current = getattr(writer, "_streaming_encoder", None)
    if not isinstance(current, StreamingVideoEncoder):
        raise RuntimeError("this LeRobot version has no streaming encoder where magvla expects it (writer)")
    if current._episode_active:
        raise RuntimeError("the streaming encoder is in the middle of an episode")
    writer._streaming_encoder = Yuv420StreamingEncoder(
        current.fps,
        rgb_encoder=current._rgb_encoder,
        queue_maxsize=current.queue_maxsize,
        encoder_threads=current._encoder_threads,
    )
    current.close()
