"""Training samples from a magvla LeRobot split, with every frame decoded and resized once.

    DS/<split>/videos/*.mp4 ──► decode each file once (PyAV, in order) ──► resize to S x S ──► frames (N, S, S, 3)
        (the resize is ``preprocess.to_model_input``, the one control time uses too)
        cached as DS/.magvla_cache/<split>/frames_<S>.npy (memory-mapped; rebuilt when the videos change; outside
        the split folders, so LeRobot's tools and the hub never carry it; DS/<split>/.magvla_cache for a split
        that is not part of a magvla dataset)
    DS/<split>/data/*.parquet ──► state (N, 4), action (N, 4) ticks, phase (N,), episode (N,), prompt per episode

A sample at row t of episode e (rows e0..e1):
    frames      rows max(t-3, e0) .. t                (history 4; the first frames repeat at an episode's start)
    state       row t, and the state history rows max(t-W+1, e0) .. t (W = motion window)
    actions     rows t .. t+4 (chunk 5); steps past the episode's end are zero (the arms stop) and masked out of
                the metrics (``action_valid``)
    phase       row t

Rows marked ``history_only`` (before a trimmed episode's kept span: an intervention's lead-in) belong to their
episode's windows, so the first kept samples see the frames and states that really came before them, but they are
never samples themselves: ``samples`` lists the rows that are, and training draws, validation, evaluation and the
normalisation stats use only those.

LeRobot's ``LeRobotDataset(delta_timestamps=...)`` gives the same windows but decodes the 4 history frames of
every sample from the video at full resolution, each time (``benchmarks/loader.py`` measures both).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow.parquet as pq

from magvla_data.atomic import write_atomic
from magvla_data.contract import ACTION_KEY, HISTORY_ONLY_KEY, IMAGE_KEY, SPLIT_FILE, STATE_KEY
from magvla_data.dataset.videos import video_file, video_span_s
from magvla_data.errors import BadInput, ConfigError
from magvla_model.preprocess import to_model_input

if TYPE_CHECKING:
    import torch


class DataError(BadInput):
    """A split that cannot be used for training; the message names the path and the cause."""


@dataclass(frozen=True)
class AugmentConfig:
    """Photometric augmentation of the frames (the paper's; actions and prompts stay unchanged).

    Args:
        brightness: Range of the brightness factor.
        brightness_p: Probability of scaling the brightness of a sample.
        contrast: Range of the contrast factor (about the frame's mean).
        contrast_p: Probability of scaling the contrast of a sample.
    """

    brightness: tuple[float, float] = (0.85, 1.15)
    brightness_p: float = 0.5
    contrast: tuple[float, float] = (0.90, 1.10)
    contrast_p: float = 0.3

    def __post_init__(self) -> None:
        for name in ("brightness", "contrast"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ConfigError(f"AugmentConfig.{name} must be a range 0 < lo <= hi, got {(lo, hi)!r}")
        for name in ("brightness_p", "contrast_p"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"AugmentConfig.{name} must be in [0, 1]")


def augment(frames_u8: np.ndarray, config: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """One factor pair per sample, applied to all its frames alike: (T, H, W, 3) uint8 -> same."""
    x = frames_u8.astype(np.float32)
    if rng.random() < config.brightness_p:
        x *= rng.uniform(*config.brightness)
    if rng.random() < config.contrast_p:
        mean = x.mean()
        x = (x - mean) * rng.uniform(*config.contrast) + mean
    return np.clip(x, 0, 255).astype(np.uint8)


def default_cache_dir(split_root: Path) -> Path:
    """DS/.magvla_cache/<split> beside the splits of a magvla dataset, else <split>/.magvla_cache."""
    split_root = Path(split_root)
    if (split_root.parent / SPLIT_FILE).is_file():
        return split_root.parent / ".magvla_cache" / split_root.name
    return split_root / ".magvla_cache"


def _load_cache(npy: Path, meta: Path, stamp: dict[str, Any], shape: tuple[int, ...]) -> np.ndarray | None:
    """The cached frames if the cache matches the videos and is whole; None if it must be (re)built."""
    if not (npy.is_file() and meta.is_file()):
        return None
    try:
        if json.loads(meta.read_text()) != stamp:
            return None
        frames = np.load(npy, mmap_mode="r")
    except (ValueError, OSError, EOFError, UnicodeDecodeError):  # cut short or overwritten: derived data, rebuild
        return None
    return frames if frames.shape == shape and frames.dtype == np.uint8 else None


def _fingerprint(files: list[Path]) -> list[list[Any]]:
    return [[str(f.name), f.stat().st_size, f.stat().st_mtime_ns] for f in files]


def _decode_resized(path: Path, size: int) -> np.ndarray:
    import av

    with av.open(str(path)) as container:
        frames = [to_model_input(f.to_ndarray(format="rgb24"), size) for f in container.decode(video=0)]
    return np.stack(frames)


def batch_to(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    """A batch with its tensors on ``device`` (prompts, ids and frames stay as they are)."""
    import torch

    return {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


class SplitData:
    """One split: tabular arrays in memory, frames (N, S, S, 3) uint8 memory-mapped from the cache.

    Args:
        split_root: DS/<split> (a LeRobot v3 dataset written by ``magvla build-dataset``).
        image_size: S, the side the frames are resized to (the backbone's image_size).
        history: Frames per sample.
        chunk: Actions per sample.
        motion_window: States in the state history.
        cache_dir: Where the decoded frames are kept (default DS/<split>/.magvla_cache).
    """

    def __init__(
        self,
        split_root: Path,
        image_size: int,
        history: int = 4,
        chunk: int = 5,
        motion_window: int = 4,
        cache_dir: Path | None = None,
    ) -> None:
        self.root = Path(split_root)
        self.image_size, self.history, self.chunk, self.motion_window = image_size, history, chunk, motion_window
        info_path = self.root / "meta" / "info.json"
        if not info_path.is_file():
            raise DataError(f"{self.root}: not a LeRobot dataset split (no meta/info.json)")
        data_files = sorted((self.root / "data").rglob("*.parquet"))
        if not data_files:
            raise DataError(f"{self.root}: no data parquet files")
        table = _concat(data_files)
        missing = {STATE_KEY, ACTION_KEY, "phase", "episode_index", "frame_index"} - set(table.column_names)
        if missing:
            raise DataError(f"{self.root}: not a magvla dataset (no {', '.join(sorted(missing))} column)")
        self.state = np.asarray(table.column(STATE_KEY).to_pylist(), dtype=np.float32)
        self.action = np.asarray(table.column(ACTION_KEY).to_pylist(), dtype=np.float32)
        self.phase = np.asarray(table.column("phase").to_pylist(), dtype=np.int64).reshape(-1)
        self.episode = np.asarray(table.column("episode_index").to_pylist(), dtype=np.int64)
        self.frame_index = np.asarray(table.column("frame_index").to_pylist(), dtype=np.int64)
        history_only = np.zeros(len(self.phase), dtype=bool)  # datasets built before the column have none
        if HISTORY_ONLY_KEY in table.column_names:
            history_only = np.asarray(table.column(HISTORY_ONLY_KEY).to_pylist(), dtype=np.int64).reshape(-1) == 1
        self.samples = np.flatnonzero(~history_only)  # (M,) the rows that are samples
        if not len(self.samples):
            raise DataError(f"{self.root}: every row is history-only (no samples)")
        order = np.lexsort((self.frame_index, self.episode))
        if not (order == np.arange(len(order))).all():
            raise DataError(f"{self.root}: rows are not ordered by episode and frame")
        episodes = _concat(sorted((self.root / "meta" / "episodes").rglob("*.parquet"))).to_pylist()
        self.episodes = sorted(episodes, key=lambda e: e["episode_index"])
        self.prompts = {int(e["episode_index"]): str(e["tasks"][0]) for e in self.episodes}
        self.tasks = self._task_letters()
        starts = {int(e["episode_index"]): int(e["dataset_from_index"]) for e in self.episodes}
        ends = {int(e["episode_index"]): int(e["dataset_to_index"]) for e in self.episodes}
        self.ep_start = np.array([starts[e] for e in self.episode], dtype=np.int64)
        self.ep_end = np.array([ends[e] for e in self.episode], dtype=np.int64)  # exclusive
        self.frames = self._cached_frames(cache_dir or default_cache_dir(self.root))

    @classmethod
    def for_policy(cls, split_root: Path, config: Any, cache_dir: Path | None = None) -> SplitData:
        """The split with the frame size, history, chunk and motion window of a ``PolicyConfig``."""
        bb = config.backbone
        return cls(split_root, bb.image_size, bb.history, config.head.chunk, config.phase.motion_window, cache_dir)

    def __len__(self) -> int:
        return len(self.phase)

    def _task_letters(self) -> dict[int, str]:
        """Episode -> task letter, from the dataset's split.json (the prompt's task otherwise unknown: '?')."""
        split_json = self.root.parent / SPLIT_FILE
        letters: dict[int, str] = {}
        if split_json.is_file():
            mapping = json.loads(split_json.read_text())["episodes"]
            for entry in mapping.values():
                if entry["split"] == self.root.name:
                    letters[int(entry["episode_index"])] = entry["task"]
        return {int(e["episode_index"]): letters.get(int(e["episode_index"]), "?") for e in self.episodes}

    # -- frames ----------------------------------------------------------------------------------------------
    def _cached_frames(self, cache_dir: Path) -> np.ndarray:
        info = json.loads((self.root / "meta" / "info.json").read_text())
        episode_files = [video_file(self.root, info, e) for e in self.episodes]  # LeRobot's layout, per episode
        if not episode_files:
            raise DataError(f"{self.root}: no episodes with videos of {IMAGE_KEY}")
        for e, path in zip(self.episodes, episode_files, strict=True):
            if not path.is_file():
                raise DataError(f"{path}: video of episode {e['episode_index']} is missing")
        files = sorted(set(episode_files))
        s = self.image_size
        npy, meta = cache_dir / f"frames_{s}.npy", cache_dir / f"frames_{s}.json"
        stamp = {"videos": _fingerprint(files), "rows": len(self)}
        cached = _load_cache(npy, meta, stamp, (len(self), s, s, 3))
        if cached is not None:
            return cached
        # no cache yet, a stale one, or a damaged one: (re)build it
        frames = self._decode_all(float(info["fps"]), episode_files)
        cache_dir.mkdir(parents=True, exist_ok=True)
        tmp = npy.with_suffix(f".tmp{os.getpid()}.npy")
        try:
            np.save(tmp, frames)
            os.replace(tmp, npy)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        write_atomic(meta, json.dumps(stamp))
        return np.load(npy, mmap_mode="r")

    def _decode_all(self, fps: float, episode_files: list[Path]) -> np.ndarray:
        """Decode each video file once, in order, and place its frames at their dataset rows."""
        by_file: dict[Path, np.ndarray] = {}
        out = np.zeros((len(self), self.image_size, self.image_size, 3), np.uint8)
        for e, where in zip(self.episodes, episode_files, strict=True):
            if where not in by_file:
                by_file = {where: _decode_resized(where, self.image_size)}  # files are visited in order: keep one
            video = by_file[where]
            first = int(round(video_span_s(e)[0] * fps))
            lo, hi = int(e["dataset_from_index"]), int(e["dataset_to_index"])
            if first + (hi - lo) > len(video):
                raise DataError(f"{self.root}: episode {e['episode_index']} has fewer video frames than rows")
            out[lo:hi] = video[first : first + (hi - lo)]
        return out

    # -- samples ---------------------------------------------------------------------------------------------
    def window_rows(self, t: int, length: int) -> np.ndarray:
        """Rows t-length+1 .. t, clamped at the episode's first row."""
        return np.maximum(np.arange(t - length + 1, t + 1), self.ep_start[t])

    def action_chunk(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """(actions (K, 4) ticks, valid (K,) bool) from row t; zero past the episode's end."""
        rows = np.arange(t, t + self.chunk)
        valid = rows < self.ep_end[t]
        actions = np.zeros((self.chunk, self.action.shape[1]), np.float32)
        actions[valid] = self.action[rows[valid]]
        return actions, valid

    def batch(
        self,
        rows: np.ndarray,
        augment_config: AugmentConfig | None = None,
        rng: np.random.Generator | None = None,
    ) -> dict[str, Any]:
        """A batch for ``MagVLAPolicy.forward`` / ``predict``: frames (B, T, S, S, 3) uint8 and tensors."""
        import torch

        frames = np.stack([self.frames[self.window_rows(int(t), self.history)] for t in rows])
        if augment_config is not None:
            gen = rng or np.random.default_rng(0)
            frames = np.stack([augment(f, augment_config, gen) for f in frames])
        chunks = [self.action_chunk(int(t)) for t in rows]
        return {
            "rows": np.asarray(rows),
            "frames": frames,
            "frame_ids": [[int(r) for r in self.window_rows(int(t), self.history)] for t in rows],
            "prompts": [self.prompts[int(self.episode[t])] for t in rows],
            "state": torch.from_numpy(self.state[rows]),
            "state_history": torch.from_numpy(
                np.stack([self.state[self.window_rows(int(t), self.motion_window)] for t in rows])
            ),
            "actions": torch.from_numpy(np.stack([c[0] for c in chunks])),
            "action_valid": torch.from_numpy(np.stack([c[1] for c in chunks])),
            "phase": torch.from_numpy(self.phase[rows]),
        }

    def copycat_error(self) -> np.ndarray:
        """(N,) per row: how wrong copying the past is, the mean |a_t+k - a_t-1| / std(a) over the valid
        steps k of the row's chunk (a_t-1 = 0 at an episode's first row, as the state history pads it; at a
        trimmed episode's first kept row it is the history row's, the motion before the trim). High where the arms
        turn, stop or start: the keyframes that a policy reading its own last step gets wrong."""
        std = np.maximum(self.action[self.samples].std(0), 1e-3)
        rows = np.arange(len(self))
        last = np.where((rows - 1 >= self.ep_start)[:, None], self.action[np.maximum(rows - 1, 0)], 0.0)
        total = np.zeros(len(self))
        count = np.zeros(len(self))
        for k in range(self.chunk):
            valid = rows + k < self.ep_end
            ahead = self.action[np.minimum(rows + k, len(self) - 1)]
            total += np.where(valid, (np.abs(ahead - last) / std).mean(1), 0.0)
            count += valid
        return total / np.maximum(count, 1)

    def stats(self) -> dict[str, list[float]]:
        """Mean / std of states and actions, and the states' range, over this split's samples (use the train
        split's only; history-only rows are another controller's motion, not the demonstrations')."""
        state, action = self.state[self.samples], self.action[self.samples]
        return {
            "state_min": state.min(0).tolist(),
            "state_max": state.max(0).tolist(),
            "state_mean": state.mean(0).tolist(),
            "state_std": np.maximum(state.std(0), 1e-3).tolist(),
            "action_mean": action.mean(0).tolist(),
            "action_std": np.maximum(action.std(0), 1e-3).tolist(),
        }


def _concat(files: list[Path]) -> Any:
    import pyarrow as pa

    return pa.concat_tables([pq.read_table(f) for f in files]) if len(files) > 1 else pq.read_table(files[0])
