"""The one door to LeRobot's internals: every non-public LeRobot name magvla uses, written for lerobot 0.6.1.

magvla builds datasets with LeRobot's public API (``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` /
``finalize``) and reads them with ``LeRobotDataset``. What the build needs beyond it has no public API in 0.6.1:

- its own encoder in LeRobot's writer (``install_encoder``): ``create`` takes the encoder's settings, not an
  encoder. ``Yuv420StreamingEncoder`` subclasses ``StreamingVideoEncoder`` (its per-episode state:
  ``_ENCODER_STATE``) and the private per-camera thread ``_CameraEncoderThread``, and takes the place of
  ``dataset.writer._streaming_encoder``;
- an episode's video encoded ahead handed to ``save_episode`` (``use_encoded``), so that LeRobot files a finished
  MP4 instead of encoding the frames ``add_frame`` was given;
- ``save_episode`` without its per-row embedding pass when nothing needs embedding
  (``embedding_only_what_needs_it``: ``dataset_writer.embed_images`` swapped while the build writes);
- the image statistics of an episode (``PixelQuantileStats``): LeRobot's ``RunningQuantileStats``, bit for bit,
  with its minimum, maximum, mean and histograms counted from each channel's 256 levels (its running state is
  private);
- ``meta/stats.json`` in the dataset's feature order (``order_stats``): LeRobot aggregates the statistics over a
  ``set`` of feature names, so the order followed the interpreter's string-hash seed;
- async inference (``lerobot[async]``, imported only when asked): Mag-VLA in LeRobot's ``PolicyServer``
  (``magvla_policy_server``, ``serve_policy``: ``magvla-policy-server``), and a ``RobotClient`` that times each
  chunk's arrival (``timed_robot_client``, for the benchmark).

Importing this module checks the installed version (``check_version``): another LeRobot is named in one line,
before anything is written. tests/dataset/test_lerobot_compat.py pins each behaviour relied on here, so that a
LeRobot that changes one fails there, by name.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.metadata
import json
import queue
import shutil
import tempfile
import threading
from collections.abc import Iterator
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.datasets.compute_stats import RunningQuantileStats
from lerobot.datasets.video_utils import StreamingVideoEncoder, _CameraEncoderThread

from magvla_data.dataset.encoder import EncodedEpisode, encode_episode
from magvla_data.errors import WrongEnvironment

LEROBOT_VERSION = "0.6.1"  # the version this module was written and tested for (pyproject.toml pins it)

# the per-episode state of LeRobot's StreamingVideoEncoder that Yuv420StreamingEncoder reads and sets
_ENCODER_STATE = (
    "_episode_active",
    "_dropped_frames",
    "_frame_queues",
    "_result_queues",
    "_threads",
    "_stop_events",
    "_video_paths",
    "_rgb_encoder",
    "_encoder_threads",
)


def check_version(found: str | None = None) -> None:
    """Refuse a LeRobot other than ``LEROBOT_VERSION`` (``found``: the installed one, read when None)."""
    found = found if found is not None else importlib.metadata.version("lerobot")
    if found != LEROBOT_VERSION:
        raise WrongEnvironment(
            f"lerobot {found} is installed; magvla's dataset writer is written for lerobot {LEROBOT_VERSION} "
            f"(pip install lerobot=={LEROBOT_VERSION})"
        )


check_version()


class PixelQuantileStats(RunningQuantileStats):
    """LeRobot's ``RunningQuantileStats`` of uint8 pixels (N, C), the same statistics bit for bit: each update
    counts every channel's 256 levels once (``np.bincount``), and the minimum, the maximum, the mean and the
    histograms come from those counts instead of reductions and a sort over every pixel (the mean: a float32 sum
    of integers below 2**24 is exact in any order, then numpy's own division; the mean of squares is LeRobot's
    arithmetic). Other inputs go to LeRobot's ``update``. Reads and sets the parent's private running state
    (``_count``, ``_mean``, ``_mean_of_squares``, ``_min``, ``_max``, ``_histograms``, ``_bin_edges``)."""

    _LEVELS = np.arange(256, dtype=np.float32)  # the values a uint8 pixel becomes in LeRobot's float32
    _LEVEL_SUM = np.arange(256, dtype=np.int64)

    def update(self, batch: np.ndarray) -> None:
        if batch.dtype != np.uint8:
            super().update(batch)
            return
        pixels = batch.reshape(-1, batch.shape[-1])
        counts = [np.bincount(channel, minlength=256) for channel in np.ascontiguousarray(pixels.T)]  # (C,) x (256,)
        present = [np.flatnonzero(c) for c in counts]
        new_min = np.array([levels[0] for levels in present], dtype=np.float32)
        new_max = np.array([levels[-1] for levels in present], dtype=np.float32)
        values = pixels.astype(np.float32)
        num_elements, vector_length = values.shape
        if 255 * num_elements < 2**24:  # np.mean's float32 sum, exact: its division (np.intp count), as numpy does
            batch_mean = np.array([self._LEVEL_SUM @ c for c in counts], dtype=np.float32)
            np.true_divide(batch_mean, np.intp(num_elements), out=batch_mean, casting="unsafe")
        else:
            batch_mean = np.mean(values, axis=0)
        batch_mean_of_squares = np.mean(values**2, axis=0)
        if self._count == 0:  # RunningQuantileStats.update's first batch, step for step
            self._mean, self._mean_of_squares = batch_mean.copy(), batch_mean_of_squares.copy()
            self._min, self._max = new_min, new_max
            self._histograms = [np.zeros(self._num_quantile_bins) for _ in range(vector_length)]
            self._bin_edges = [
                np.linspace(self._min[i] - 1e-10, self._max[i] + 1e-10, self._num_quantile_bins + 1)
                for i in range(vector_length)
            ]
        else:
            if vector_length != self._mean.size:
                raise ValueError("The length of new vectors does not match the initialized vector length.")
            grown = np.any(new_max > self._max) or np.any(new_min < self._min)
            self._max = np.maximum(self._max, new_max)
            self._min = np.minimum(self._min, new_min)
            if grown:
                self._adjust_histograms()
        self._count += num_elements
        self._mean += (batch_mean - self._mean) * (num_elements / self._count)
        self._mean_of_squares += (batch_mean_of_squares - self._mean_of_squares) * (num_elements / self._count)
        for i, level_counts in enumerate(counts):  # np.histogram of the pixels = of the levels weighted by counts
            hist, _ = np.histogram(self._LEVELS, bins=self._bin_edges[i], weights=level_counts)
            self._histograms[i] += hist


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


def install_encoder(dataset: Any) -> None:
    """Replace a freshly created ``LeRobotDataset``'s streaming encoder with ``Yuv420StreamingEncoder``."""
    writer: Any = getattr(dataset, "writer", None)
    current = getattr(writer, "_streaming_encoder", None)
    if not isinstance(current, StreamingVideoEncoder):
        raise RuntimeError("this LeRobot version has no streaming encoder where magvla expects it (writer)")
    missing = [name for name in _ENCODER_STATE if not hasattr(current, name)]
    if missing:
        raise RuntimeError(f"LeRobot's streaming encoder lacks {', '.join(missing)}, which magvla's encoder uses")
    if current._episode_active:
        raise RuntimeError("the streaming encoder is in the middle of an episode")
    writer._streaming_encoder = Yuv420StreamingEncoder(
        current.fps,
        rgb_encoder=current._rgb_encoder,
        queue_maxsize=current.queue_maxsize,
        encoder_threads=current._encoder_threads,
    )
    current.close()


def use_encoded(dataset: Any, video: Future[EncodedEpisode]) -> None:
    """Hand the next episode's video, encoded ahead, to the writer's ``Yuv420StreamingEncoder`` (before its first
    ``add_frame``): ``save_episode`` then files it, and refuses it if its frame count differs from the frames
    added."""
    encoder = dataset.writer._streaming_encoder
    if not isinstance(encoder, Yuv420StreamingEncoder):
        raise RuntimeError("use_encoded needs the writer's encoder from install_encoder")
    encoder.encoded = video


@contextlib.contextmanager
def embedding_only_what_needs_it() -> Iterator[None]:
    """LeRobot's ``save_episode`` without its per-row pass over an episode's table when nothing needs embedding.

    Before writing an episode's Parquet file, LeRobot's writer runs ``datasets``' ``embed_table_storage`` over
    the table one row at a time (``embed_images``), which embeds image and audio files. A build's features are
    videos and numbers, so each row would be rebuilt unchanged, on the main thread (docs/benchmarks.md).
    Within this block an episode whose features need no embedding is written as it is: the same tables
    (tests/dataset/test_build.py), without the skipped pass's ``datasets`` fingerprint in the metadata.
    """
    import datasets
    from lerobot.datasets import dataset_writer

    original = dataset_writer.embed_images

    def embed_images(dataset: Any) -> Any:
        needs = datasets.features.features.require_storage_embed
        return original(dataset) if any(needs(f) for f in dataset.features.values()) else dataset

    dataset_writer.embed_images = embed_images
    try:
        yield
    finally:
        dataset_writer.embed_images = original


def order_stats(split_root: Path, keys: list[str]) -> None:
    """``meta/stats.json`` of a finalized dataset with its features in ``keys``' order (the dataset's features).

    The values are kept exactly as LeRobot wrote them (the JSON is reordered, not re-serialised from numbers), so
    two builds of the same sessions write the same file.
    """
    from lerobot.datasets.utils import STATS_PATH
    from lerobot.utils.io_utils import write_json

    path = split_root / STATS_PATH
    stats = json.loads(path.read_text())
    order = [k for k in keys if k in stats] + sorted(k for k in stats if k not in keys)
    write_json({k: stats[k] for k in order}, path)


# -- async inference (lerobot.async_inference, lerobot[async]) ----------------------------------------------------


@functools.cache
def magvla_policy_server() -> type:
    """LeRobot's async-inference ``PolicyServer`` serving Mag-VLA (``magvla-policy-server``; imported when asked: it
    needs ``grpcio``). Four changes, each to a private part of 0.6.1's server (tests/plugins/test_async_inference.py
    pins them):

    - ``magvla`` joins ``constants.SUPPORTED_POLICIES`` (the server refuses a policy type not listed there; the list
      object is the one ``policy_server`` imported, so the server sees it);
    - a saved Mag-VLA policy names no input features: the robot's are given to it when the client sends its policy
      instructions (``SendPolicyInstructions``), so that the microscope frame reaches it at the robot's size;
    - every observation the client sends joins the policy's histories (``_enqueue_observation``), including those
      the server filters out (a timestep it already predicted, a state within 1 tick of the last one): Mag-VLA's
      history is one frame per control step, as in training, not one per inference;
    - an inference takes the chunk from those histories (``_get_action_chunk``: ``MagvlaPolicy.infer_chunk``), not
      from the observation again; the policy's state is behind a lock (the gRPC threads observe while one infers).
    """
    from lerobot.async_inference import constants
    from lerobot.async_inference.helpers import raw_observation_to_observation
    from lerobot.async_inference.policy_server import PolicyServer
    from lerobot.utils.feature_utils import dataset_to_policy_features

    if "magvla" not in constants.SUPPORTED_POLICIES:
        constants.SUPPORTED_POLICIES.append("magvla")

    class MagvlaPolicyServer(PolicyServer):  # type: ignore[misc]
        def __init__(self, config: Any) -> None:
            super().__init__(config)
            self._policy_lock = threading.Lock()

        @property
        def _serves_magvla(self) -> bool:
            return getattr(self.policy, "name", "") == "magvla"

        def SendPolicyInstructions(self, request: Any, context: Any) -> Any:  # noqa: N802 (gRPC's name)
            reply = super().SendPolicyInstructions(request, context)
            if self._serves_magvla:
                config = self.policy.config
                config.jpeg_quality = int(getattr(self.config, "jpeg_quality", 0))  # the server's --jpeg_quality
                if not config.input_features:
                    # a saved Mag-VLA policy names no input features (its preprocessing is its own): the robot's, so
                    # that the server passes the microscope frame at the robot's size (LeRobot resizes to these)
                    config.input_features = dataset_to_policy_features(self.lerobot_features)
            return reply

        def _enqueue_observation(self, obs: Any) -> bool:
            if self._serves_magvla:
                batch = raw_observation_to_observation(
                    obs.get_observation(), self.lerobot_features, self.policy_image_features
                )
                with self._policy_lock:
                    self.policy.observe(self.preprocessor(batch))
            return bool(super()._enqueue_observation(obs))

        def _get_action_chunk(self, observation: dict[str, Any]) -> Any:
            if not self._serves_magvla:
                return super()._get_action_chunk(observation)
            with self._policy_lock:
                chunk = self.policy.infer_chunk()
            return chunk[:, : self.actions_per_chunk, :]

    return MagvlaPolicyServer


@functools.cache
def timed_robot_client() -> type:
    """LeRobot's async-inference ``RobotClient`` that also keeps, for each action chunk it receives, the seconds from
    its observation's capture to the chunk's arrival (``chunk_latency_s``; benchmarks/async_inference.py), through
    the private ``_aggregate_action_queues`` it calls once per chunk with the chunk's ``TimedAction`` list (the
    first one's timestamp is its observation's capture time, ``time.time()``)."""
    import time

    from lerobot.async_inference.robot_client import RobotClient

    class TimedRobotClient(RobotClient):  # type: ignore[misc]
        def __init__(self, config: Any) -> None:
            super().__init__(config)
            self.chunk_latency_s: list[float] = []

        def _aggregate_action_queues(self, incoming_actions: list[Any], aggregate_fn: Any = None) -> None:
            if incoming_actions:
                self.chunk_latency_s.append(time.time() - incoming_actions[0].get_timestamp())
            super()._aggregate_action_queues(incoming_actions, aggregate_fn)

    return TimedRobotClient


def serve_policy(config: Any) -> None:
    """``lerobot.async_inference.policy_server.serve`` with ``magvla_policy_server()``: a gRPC server on
    ``config.host:config.port`` until it is stopped (Ctrl-C)."""
    from concurrent import futures

    import grpc
    from lerobot.transport import services_pb2_grpc

    server_impl = magvla_policy_server()(config)
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    services_pb2_grpc.add_AsyncInferenceServicer_to_server(server_impl, server)
    server.add_insecure_port(f"{config.host}:{config.port}")
    server_impl.logger.info(f"PolicyServer started on {config.host}:{config.port}")
    server.start()
    try:
        server.wait_for_termination()
    finally:
        server.stop(grace=None)
