"""How a build writes: each split one ``LeRobotDataset`` through LeRobot's ``create`` / ``add_frame`` /
``save_episode`` / ``finalize``, each episode's video encoded ahead (``encoder.EncodeAhead``) and handed to
``save_episode`` through ``lerobot_compat``; ``features`` and ``frame_values`` are the one definition of a row.
"""

from __future__ import annotations

import contextlib
import logging
import os
import warnings
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from magvla_data.contract import (
    ACTION_KEY,
    ACTION_NAMES,
    HISTORY_ONLY_KEY,
    IMAGE_KEY,
    STATE_KEY,
    STATE_NAMES,
)
from magvla_data.dataset.config import DEFAULT_CRF, BuildConfig, DatasetBuildError
from magvla_data.dataset.language import write_language_columns
from magvla_data.frames import resize_frame
from magvla_data.jpeg import decode_jpeg
from magvla_data.video import quiet_ffmpeg

if TYPE_CHECKING:
    from magvla_data.dataset.collect import SourceEpisode
    from magvla_data.dataset.encoder import EncodedEpisode


def features(frame_shape: tuple[int, int, int]) -> dict[str, dict[str, Any]]:
    """The dataset's features; the video's shape is the recorded frames' (H, W, 3)."""
    return {
        IMAGE_KEY: {"dtype": "video", "shape": list(frame_shape), "names": ["height", "width", "channels"]},
        STATE_KEY: {"dtype": "float32", "shape": [4], "names": STATE_NAMES},
        ACTION_KEY: {"dtype": "float32", "shape": [4], "names": ACTION_NAMES},
        "phase": {"dtype": "int64", "shape": [1], "names": ["phase"]},
        "capture_time_s": {"dtype": "float64", "shape": [1], "names": ["capture_time_s"]},
        HISTORY_ONLY_KEY: {"dtype": "int64", "shape": [1], "names": [HISTORY_ONLY_KEY]},
    }


def frame_values(data: Any, k: int, image: np.ndarray, prompt: str) -> dict[str, Any]:
    """Row ``k`` of an episode's 10 Hz ``data`` for LeRobot's ``add_frame``: a value for every key of ``features``
    (and the task), so whatever writes rows writes the same features."""
    return {
        IMAGE_KEY: image,
        STATE_KEY: data.state_ticks[k],
        ACTION_KEY: data.action_ticks[k],
        "phase": np.array([data.phase[k]], dtype=np.int64),
        "capture_time_s": np.array([data.capture_time_s[k]], dtype=np.float64),
        HISTORY_ONLY_KEY: np.array([int(k < data.history_rows)], dtype=np.int64),
        "task": prompt,
    }


def quiet_lerobot() -> None:
    """Offline, and no progress bars or INFO chatter from LeRobot, HF datasets and FFmpeg."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")
    warnings.filterwarnings("ignore", message="Cannot enable progress bars")
    with contextlib.suppress(ImportError):
        import datasets

        datasets.disable_progress_bars()
    logging.getLogger("lerobot").setLevel(logging.ERROR)
    quiet_ffmpeg()


def import_the_writer() -> None:
    """Import what ``_write_split`` uses (LeRobot, torch): done once per process, then free."""
    quiet_lerobot()
    import lerobot.datasets.lerobot_dataset  # noqa: F401

    import magvla_data.dataset.lerobot_compat  # noqa: F401  (checks the LeRobot version)


def encoder_config(config: BuildConfig) -> Any:
    """LeRobot's encoder settings for ``config`` (an ``RGBEncoderConfig``)."""
    from lerobot.configs.video import RGBEncoderConfig

    preset: int | str | None = config.preset
    if preset is not None and config.vcodec == "libsvtav1":
        preset = int(preset)
    crf = config.crf or DEFAULT_CRF[config.vcodec]
    return RGBEncoderConfig(vcodec=config.vcodec, crf=crf, g=config.gop, preset=preset)


def grid_frames(source: SourceEpisode, frame_shape: tuple[int, int, int]) -> Callable[[], Iterator[np.ndarray]]:
    """The RGB frames of ``source``'s 10 Hz grid in order, at ``frame_shape`` (H, W, 3: ``frames.resize_frame``
    where it is not the recorded one), decoded as they are taken (on the encoding thread: OpenCV releases the GIL
    while it decodes)."""
    height, width = frame_shape[:2]

    def frames() -> Iterator[np.ndarray]:
        for idx in source.data.frame_indices:
            rgb = decode_jpeg(source.raw.frames[int(idx)].jpeg)
            if rgb is None:
                raise DatasetBuildError(f"{source.path}: damaged: frame {int(idx)} is not a decodable JPEG")
            yield resize_frame(rgb, width, height)

    return frames


def write_split(
    root: Path,
    split: str,
    episodes: list[tuple[SourceEpisode, str, Future[EncodedEpisode]]],
    config: BuildConfig,
    on_frame: Callable[[], None],
    frame_shape: tuple[int, int, int],
) -> None:
    quiet_lerobot()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(
        f"magvla/{split}",
        fps=config.fps,
        features=features(frame_shape),
        root=root / split,
        robot_type="magvla_bimanual",
        use_videos=True,
        streaming_encoding=True,
        encoder_queue_maxsize=64,
        video_backend="pyav",
        rgb_encoder=encoder_config(config),
    )
    from magvla_data.dataset import lerobot_compat

    lerobot_compat.install_encoder(ds)  # LeRobot's encoder, which takes each episode's video from EncodeAhead
    try:
        with lerobot_compat.embedding_only_what_needs_it():
            for source, prompt, video in episodes:
                _write_episode(ds, source, prompt, video, on_frame, frame_shape)
    except BaseException:
        # LeRobot's writers closed now, not later by a finaliser that would write into the partial folder after
        # the caller removed it (an interrupted build left meta/episodes/chunk-000/file-000.parquet behind)
        with contextlib.suppress(Exception):
            ds.writer.cancel_pending_videos()
        with contextlib.suppress(Exception):
            ds.finalize()
        raise
    ds.finalize()
    lerobot_compat.order_stats(root / split, list(ds.meta.features))
    if not config.no_language_columns:
        write_language_columns(root / split)  # the phases as LeRobot's subtasks too


def _write_episode(
    ds: Any,
    source: SourceEpisode,
    prompt: str,
    video: Future[EncodedEpisode],
    on_frame: Callable[[], None],
    frame_shape: tuple[int, int, int],
) -> None:
    """One episode through LeRobot's ``add_frame`` / ``save_episode``, its video from ``video`` (``EncodeAhead``).

    ``add_frame`` checks each frame's features and counts the video's frames; the pixels it is given for the
    video are not read (the encoder has them), so a read-only view of one zero of the frame's shape stands in.
    """
    from magvla_data.dataset.lerobot_compat import use_encoded

    d = source.data
    use_encoded(ds, video)
    pixels = np.broadcast_to(np.zeros((), np.uint8), frame_shape)
    for k in range(len(d.frame_indices)):
        ds.add_frame(frame_values(d, k, pixels, prompt))
    ds.save_episode()
    for _ in range(len(d.frame_indices)):
        on_frame()
