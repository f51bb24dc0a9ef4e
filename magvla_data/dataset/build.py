"""``magvla build-dataset``: raw sessions -> LeRobot v3 datasets, one per split, built with LeRobot's own API.

    RAW sessions ──► complete episodes + their phase labels ──► validate & resample to 10 Hz (resample.py)
      ──► stratified, seeded split (split.py) ──► prompt per episode (prompts.py)
      ──► LeRobotDataset.create / add_frame / save_episode / finalize per split, in DS.partial
      ──► split.json, README.md, meta/magvla.json ──► rename DS.partial -> DS

The output appears complete or not at all. Every episode is checked first: chunk CRCs, the frame count against the
manifest and the end record, whole JPEG frames; a damaged one refuses the build (or, with --skip-damaged, is left
out and listed in the summary's ``dropped`` and the dataset card).

Every problem with the input is found BEFORE anything is written and reported as one line naming the episode.
Each episode's video is encoded ahead of LeRobot's bookkeeping, two episodes at a time, on threads that decode the
grid's JPEGs as they go (``encoder.EncodeAhead``); LeRobot's ``save_episode`` files each finished video, whose frame
count is checked against the episode's.
"""

from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing
import os
import shutil
import warnings
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from magvla_data import __version__
from magvla_data.atomic import OutputLock, folder_output
from magvla_data.contract import (
    ACTION_KEY,
    ACTION_NAMES,
    DATASET_FPS,
    HISTORY_ONLY_KEY,
    IMAGE_KEY,
    SPLIT_FILE,
    STATE_KEY,
    STATE_NAMES,
)
from magvla_data.dataset.hub import front_matter
from magvla_data.dataset.resample import EpisodeDataError, Resampled, resample
from magvla_data.dataset.split import SPLITS, stratified_split
from magvla_data.errors import BadInput, ConfigError
from magvla_data.jpeg import decode_jpeg, jpeg_shape
from magvla_data.labels import read_sidecar
from magvla_data.prompts import PROMPTS, assign_prompt
from magvla_data.record.curation import Curation, CurationError, content_hash, with_history
from magvla_data.record.reader import DamagedEpisodeError, RawEpisode, read_checked
from magvla_data.record.session import Session, SessionError
from magvla_data.video import quiet_ffmpeg

if TYPE_CHECKING:
    from magvla_data.dataset.encoder import EncodedEpisode

FPS = DATASET_FPS
VIDEO_CODECS = ("h264", "libsvtav1", "hevc")
DEFAULT_CRF = {"h264": 23, "libsvtav1": 30, "hevc": 28}
DUPLICATES = ("refuse", "drop", "keep")


class DatasetBuildError(BadInput):
    """Input that cannot be built; the message names the episode or path and the cause."""


@dataclass(frozen=True)
class BuildConfig:
    """A dataset build.

    Args:
        ratio: Share of the episodes in train : val : test (a ratio; see ``split.split_counts`` for rounding).
        seed: Seed of the split and the prompt assignment.
        fps: Target rate, Hz.
        tolerance_s: Largest distance from a grid time to the frame used for it, s.
        allow_gaps: Build episodes with video gaps (the nearest frame is used) instead of refusing them.
        vcodec: Video codec (LeRobot encoder name); libsvtav1 by default, chosen by measurement (docs/dataset.md).
        crf: Video quality; None takes the codec's usual value (libsvtav1 30, h264 23, hevc 28).
        gop: Key-frame interval, frames. LeRobot's default is 2; 10 (one key frame a second at 10 Hz) encodes
            twice as fast and a third the size at the same quality, for a slower random seek
            (docs/benchmarks.md); magvla's loader decodes each video once, in order, into its frame cache.
        holdout_prompts: Prompt variants per task kept out of training (val/test use only those).
        include_recovered: Also use episodes rebuilt after a crash.
        include_timeout: Also use episodes that ``--max-duration`` ended before success.
        skip_damaged: Leave out episodes that fail their integrity check (listed in the summary's ``dropped``)
            instead of refusing the build.
        overwrite: Replace an existing output (only a magvla dataset folder).
        select: ``SESSION:RANGES`` specs (``RAW:0-3,7``): a session named here gives only those episodes.
        exclude: ``SESSION:RANGES`` specs of episodes to leave out.
        duplicates: Episodes holding the same recording (content hash): ``refuse`` the build, ``drop`` all but
            the first, or ``keep`` them all in the first one's split (so none can leak from train into test).
        license: License in the card's front matter (an SPDX-style id the hub knows, e.g. cc-by-4.0).
        train_only: Sessions (paths or folder names) whose episodes all go to train; the split is drawn over the
            others (extra demonstrations that must not change val and test). Intervention episodes always train.
        history_s: Of a trimmed episode, the recording's last seconds before the kept span become history-only
            rows (``history_only`` = 1): the frames and states the first kept samples' history windows reach back
            to, as a policy in control then saw them (an intervention's lead-in before the takeover), never
            samples or metric rows themselves. 0 pads those windows with the span's first row instead.
    """

    ratio: tuple[int, int, int] = (60, 9, 6)
    seed: int = 0
    fps: int = FPS
    tolerance_s: float = 0.02
    allow_gaps: bool = False
    vcodec: str = "libsvtav1"
    crf: int | None = None
    gop: int = 10
    holdout_prompts: int = 0
    include_recovered: bool = False
    include_timeout: bool = False
    skip_damaged: bool = False
    overwrite: bool = False
    select: tuple[str, ...] = ()
    exclude: tuple[str, ...] = ()
    duplicates: str = "refuse"
    license: str = "cc-by-4.0"
    train_only: tuple[str, ...] = ()
    history_s: float = 0.5

    def __post_init__(self) -> None:
        if not 0 <= self.history_s <= 10:
            raise ConfigError(f"--history-s must be in 0..10 s, got {self.history_s!r}")
        if self.duplicates not in DUPLICATES:
            raise ConfigError(f"--duplicates must be one of {', '.join(DUPLICATES)}, got {self.duplicates!r}")
        if self.vcodec not in VIDEO_CODECS:
            raise ConfigError(f"--vcodec must be one of {', '.join(VIDEO_CODECS)}, got {self.vcodec!r}")
        if not 1 <= self.gop <= 300:
            raise ConfigError(f"--gop must be in 1..300 frames, got {self.gop!r}")
        if self.fps < 1 or 30 % self.fps:
            raise ConfigError(f"fps must divide the camera's 30 Hz, got {self.fps!r}")
        if not 0 < self.tolerance_s < 0.5 / self.fps:
            raise ConfigError(f"tolerance_s must be in (0, {0.5 / self.fps}) s")


@dataclass
class SourceEpisode:
    key: str  # "<session folder name>/episode_000003"
    path: Path
    task: str
    raw: RawEpisode  # the kept span of the recording (curation trim); JPEG bytes only for the frames ``data`` uses
    data: Resampled
    labels_source: str
    content_hash: str = ""  # of the whole recording (curation.content_hash)
    trim: tuple[float, float] | None = None
    intervention: bool = False  # a correction recorded during a rollout
    train_only: bool = False  # goes to train, outside the split (interventions, --train-only sessions)
    frame_shape: tuple[int, int, int] = (0, 0, 3)  # (H, W, 3) of the recorded frames, from the first one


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


def parse_episode_specs(specs: tuple[str, ...], raw_paths: list[Path], option: str) -> dict[int, set[int]]:
    """``SESSION:RANGES`` specs -> {index into raw_paths: episode indices}; SESSION is a path given or its name."""
    out: dict[int, set[int]] = {}
    for spec in specs:
        where, sep, ranges = spec.rpartition(":")
        if not sep or not where:
            raise DatasetBuildError(f"{option} {spec!r}: expected SESSION:EPISODES, e.g. RAW:0-3,7")
        session = session_index(where, raw_paths, f"{option} {spec!r}")
        indices: set[int] = set()
        for part in ranges.split(","):
            lo, dash, hi = part.strip().partition("-")
            try:
                a, b = int(lo), int(hi) if dash else int(lo)
            except ValueError:
                raise DatasetBuildError(f"{option} {spec!r}: {part!r} is not an episode index or range") from None
            if a < 0 or b < a:
                raise DatasetBuildError(f"{option} {spec!r}: {part!r} is not an increasing range of indices")
            indices |= set(range(a, b + 1))
        out.setdefault(session, set()).update(indices)
    return out


def session_index(where: str, raw_paths: list[Path], option: str) -> int:
    """The index into ``raw_paths`` of the session named ``where`` (a path given, or its folder name)."""
    matches = [
        i
        for i, p in enumerate(raw_paths)
        if where in (str(p), str(p).rstrip("/"), Path(p).name) or Path(where).resolve() == Path(p).resolve()
    ]
    if len(matches) != 1:
        given = ", ".join(map(str, raw_paths))
        what = "matches none" if not matches else "matches more than one"
        raise DatasetBuildError(f"{option}: {where!r} {what} of the sessions given ({given})")
    return matches[0]


def collect(
    raw_paths: list[Path],
    config: BuildConfig,
    dropped: list[dict[str, str]] | None = None,
    left_out: list[dict[str, str]] | None = None,
) -> tuple[list[SourceEpisode], list[str]]:
    """Read, validate and resample every usable episode; returns them and notes on what was skipped.

    Curation decisions are honoured: rejected episodes are left out, trimmed ones cut to their kept span.
    ``config.select`` / ``config.exclude`` choose episodes explicitly. Everything left out is appended to
    ``left_out`` with the reason. A damaged episode (integrity check, frame count against the manifest,
    undecodable frames, a missing file) refuses the build, or with ``config.skip_damaged`` is left out and
    appended to ``dropped`` too. Episodes with the same recording are refused, dropped or kept together
    (``config.duplicates``).
    """
    sources: list[SourceEpisode] = []
    notes: list[str] = []
    keys: set[str] = set()
    dropped = dropped if dropped is not None else []
    left_out = left_out if left_out is not None else []
    allowed = ("complete",) + ("recovered",) * config.include_recovered + ("timeout",) * config.include_timeout
    reads: list[tuple[int, int, str, Path, Any, tuple[float, float] | None]] = []  # episodes to read, in order
    leaving: list[tuple[tuple[int, int], dict[str, str]]] = []  # (session, episode) -> left out, in that order

    def leave_out(key: str, reason: str, where: tuple[int, int]) -> None:
        leaving.append((where, {"episode": key, "reason": reason}))

    selected = parse_episode_specs(config.select, raw_paths, "--episodes")
    excluded = parse_episode_specs(config.exclude, raw_paths, "--exclude")
    train_only = {session_index(w, raw_paths, "--train-only") for w in config.train_only}
    for n, root in enumerate(raw_paths):
        try:
            session = Session.open(Path(root), create=False)
            curation = Curation.load(session.root)
        except (SessionError, CurationError) as exc:
            raise DatasetBuildError(str(exc)) from None
        known = {e.index for e in session.episodes}
        for option, spec in (("--episodes", selected), ("--exclude", excluded)):
            missing = sorted(spec.get(n, set()) - known)
            if missing:
                raise DatasetBuildError(f"{option}: {root} has no episode {missing[0]} (it has {sorted(known)})")

        for entry in session.episodes:
            key = f"{Path(root).resolve().name}/{Path(entry.file).stem}"
            if key in keys:
                raise DatasetBuildError(f"{key}: given twice (two sessions with the same folder name?)")
            keys.add(key)
            state = curation.state(entry.index)
            if n in selected and entry.index not in selected[n]:
                leave_out(key, "not selected (--episodes)", (n, entry.index))
                continue
            if entry.index in excluded.get(n, set()):
                leave_out(key, "excluded (--exclude)", (n, entry.index))
                continue
            if entry.status == "recording" and session.live_owner:
                notes.append(f"{key}: skipped (being recorded by {session.live_owner})")
                leave_out(key, f"being recorded by {session.live_owner}", (n, entry.index))
                continue
            if entry.status not in allowed:
                why = f"{entry.status}{': ' + entry.reason if entry.reason else ''}"
                notes.append(f"{key}: skipped ({why})")
                leave_out(key, why, (n, entry.index))
                continue
            if state.rejected:
                leave_out(key, f"rejected: {state.reason} ({state.decided_at})", (n, entry.index))
                continue
            reads.append((n, entry.index, key, session.path_of(entry), entry, state.trim))
    for (n, index, key, path, entry, trim), result in zip(reads, _read_all(reads, config), strict=True):
        if isinstance(result, DamagedEpisodeError):
            if not config.skip_damaged:
                raise DatasetBuildError(f"{result}; pass --skip-damaged to build without it") from None
            dropped.append({"episode": key, "reason": str(result).removeprefix(f"{path}: ")})
            leave_out(key, str(result).removeprefix(f"{path}: "), (n, index))
            continue
        if isinstance(result, EpisodeDataError):  # names the episode itself
            raise DatasetBuildError(str(result)) from None
        if isinstance(result, ValueError):
            raise DatasetBuildError(f"{key}: {result}") from None
        data = result.data
        if data.gaps:
            notes.append(f"{key}: {data.gaps} video gap(s) bridged with the nearest frame (--allow-gaps)")
        source = SourceEpisode(key, path, entry.task, result.raw, data, result.labels.get("source", "auto"))
        source.content_hash, source.trim = result.content_hash, trim
        source.intervention = bool(result.raw.meta.get("intervention", False))
        source.train_only = source.intervention or n in train_only
        source.frame_shape = result.frame_shape
        sources.append(source)
    left_out.extend(item for _, item in sorted(leaving, key=lambda pair: pair[0]))
    sources = _handle_duplicates(sources, config.duplicates, left_out)
    _check_one_shape(sources)
    if len(sources) < 3:
        raise DatasetBuildError(
            f"{len(sources)} usable episode(s) in {', '.join(map(str, raw_paths))}; train, val and test need at least 3"
        )
    return sources, notes


def _check_one_shape(sources: list[SourceEpisode]) -> None:
    """One dataset holds one video shape: an episode recorded in another camera mode is named."""
    if not sources:
        return
    first = sources[0]
    for source in sources[1:]:
        if source.frame_shape != first.frame_shape:
            (h, w, _), (h0, w0, _) = source.frame_shape, first.frame_shape
            raise DatasetBuildError(
                f"{source.key}: frames of {w}x{h} px, but {first.key}'s are {w0}x{h0} (one dataset, one camera "
                "mode: build them separately, or leave one out with --exclude)"
            )


@dataclass(frozen=True)
class _Read:
    """What a worker hands back for one episode (see ``_read_one``)."""

    raw: RawEpisode
    labels: dict[str, Any]
    content_hash: str
    data: Resampled
    frame_shape: tuple[int, int, int]


def _read_one(
    path: Path, frames: int, status: str, trim: tuple[float, float] | None, key: str, config: BuildConfig
) -> _Read | Exception:
    """One episode read and checked, cut to its kept span, hashed, labelled and resampled (a worker's job); the
    damage or bad input as the exception object, so that the caller reports it in episode order.

    Only the JPEGs the grid uses keep their bytes (a third of a 30 Hz recording at 10 Hz; the others become
    ``b""``): the episode crosses a process boundary, and the rest would be pickled, copied and held for nothing.
    """
    try:
        recorded = read_checked(path, frames, status)
        digest = content_hash(recorded)
        # the frames within the tolerance of the oldest grid step too (jitter would lose that step otherwise)
        raw, history = with_history(recorded, trim, config.history_s + config.tolerance_s * (config.history_s > 0))
        labels = read_sidecar(path, frames=len(raw.frames) - history, trim=trim)
        data = resample(
            raw, labels["labels"], key, config.fps, config.tolerance_s, config.allow_gaps, history_frames=history
        )
    except (DamagedEpisodeError, ValueError) as exc:  # EpisodeDataError is a ValueError
        return exc
    shape = jpeg_shape(raw.frames[history].jpeg)  # whole frames: read_checked decoded them
    used = set(data.frame_indices.tolist())
    raw.frames = [f if i in used else replace(f, jpeg=b"") for i, f in enumerate(raw.frames)]
    return _Read(raw, labels, digest, data, shape)


def _read_all(
    reads: list[tuple[int, int, str, Path, Any, tuple[float, float] | None]], config: BuildConfig
) -> list[Any]:
    """``_read_one`` for every episode, in order, over both cores from 4 episodes on (reading, the integrity
    check and the hash are pure Python, the build's serial part).

    While the workers read, this process imports LeRobot for the writing that follows (seconds of one core, which
    otherwise ran alone after the reading, the other core idle); nothing is written before every read is back.
    """
    jobs = [(path, entry.frames, entry.status, trim, key, config) for _, _, key, path, entry, trim in reads]
    workers = min(2, os.cpu_count() or 1) if len(jobs) >= 4 else 1  # a worker takes ~1 s to start
    if workers == 1:
        return [_read_one(*job) for job in jobs]
    # forkserver: the caller may run threads (a progress bar), and fork() beside threads can deadlock
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("forkserver")) as pool:
        results = pool.map(_read_one, *zip(*jobs, strict=True))  # submitted now, handed back in order
        _import_the_writer()
        return list(results)


def _import_the_writer() -> None:
    """Import what ``_write_split`` uses (LeRobot, torch): done once per process, then free."""
    quiet_lerobot()
    import lerobot.datasets.lerobot_dataset  # noqa: F401

    import magvla_data.dataset.lerobot_compat  # noqa: F401  (checks the LeRobot version)


def _handle_duplicates(sources: list[SourceEpisode], mode: str, left_out: list[dict[str, str]]) -> list[SourceEpisode]:
    first: dict[str, SourceEpisode] = {}
    kept = []
    for source in sources:
        original = first.setdefault(source.content_hash, source)
        if original is source:
            kept.append(source)
        elif mode == "refuse":
            raise DatasetBuildError(
                f"{source.key}: the same recording as {original.key} (content hash {source.content_hash[:12]}); "
                "it could land in train and in test. Reject one (magvla episodes reject), or pass --duplicates "
                "drop (keep the first) or --duplicates keep (both, in one split)"
            )
        elif mode == "drop":
            left_out.append({"episode": source.key, "reason": f"duplicate of {original.key} (--duplicates drop)"})
        else:
            kept.append(source)
    return kept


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


def encoder_config(config: BuildConfig) -> Any:
    """LeRobot's encoder settings for ``config`` (an ``RGBEncoderConfig``)."""
    from lerobot.configs.video import RGBEncoderConfig

    return RGBEncoderConfig(vcodec=config.vcodec, crf=config.crf or DEFAULT_CRF[config.vcodec], g=config.gop)


def _grid_frames(source: SourceEpisode) -> Callable[[], Iterator[np.ndarray]]:
    """The RGB frames of ``source``'s 10 Hz grid in order, decoded as they are taken (on the encoding thread:
    OpenCV releases the GIL while it decodes)."""

    def frames() -> Iterator[np.ndarray]:
        for idx in source.data.frame_indices:
            rgb = decode_jpeg(source.raw.frames[int(idx)].jpeg)
            if rgb is None:
                raise DatasetBuildError(f"{source.path}: damaged: frame {int(idx)} is not a decodable JPEG")
            yield rgb

    return frames


def _write_split(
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


def _check_out(out: Path, config: BuildConfig) -> None:
    if not out.exists():
        if not out.parent.is_dir():
            raise DatasetBuildError(f"{out.parent}: directory does not exist")
        return
    if not config.overwrite:
        raise DatasetBuildError(f"{out}: already exists; pass --overwrite to replace it")
    if not out.is_dir():
        raise DatasetBuildError(f"{out}: is a file; --overwrite replaces only a dataset folder")
    if any(out.iterdir()) and not (out / SPLIT_FILE).is_file():
        raise DatasetBuildError(f"{out}: not a magvla dataset (no split.json); --overwrite will not replace it")


def build_dataset(
    raw_paths: list[Path], out: Path, config: BuildConfig, on_progress: Callable[[int, int], None] | None = None
) -> dict[str, Any]:
    """Build ``out`` (train/val/test LeRobot datasets + split.json + README.md); returns the summary.

    The dataset is built in a partial folder beside ``out`` (``partial_path``) and renamed into place; partial
    folders that killed builds left behind are removed first.
    """
    out = Path(out)
    if not out.exists() and not out.parent.is_dir():
        raise DatasetBuildError(f"{out.parent}: directory does not exist")
    with OutputLock(out, "magvla build-dataset"):  # one writer: a second build of OUT is refused, naming this one
        return _build_locked(raw_paths, out, config, on_progress)


def _build_locked(
    raw_paths: list[Path], out: Path, config: BuildConfig, on_progress: Callable[[int, int], None] | None
) -> dict[str, Any]:
    _check_out(out, config)
    dropped: list[dict[str, str]] = []
    left_out: list[dict[str, str]] = []
    sources, notes = collect(raw_paths, config, dropped, left_out)
    unique = {s.content_hash: s for s in reversed(sources)}  # the first of each recording
    # the split is drawn over the other episodes alone, so adding corrections (interventions: a policy's
    # corrections, not whole demonstrations) or --train-only sessions leaves val and test as they were
    originals = sorted((s for s in unique.values() if not s.train_only), key=lambda s: s.key)
    if len(originals) < 3:
        raise DatasetBuildError(
            f"{len(originals)} distinct recording(s) outside train-only sessions and interventions; train, val and "
            "test need at least 3"
        )
    assignment = stratified_split([s.key for s in originals], [s.task for s in originals], config.ratio, config.seed)
    assignment.update({s.key: "train" for s in unique.values() if s.train_only})
    for source in sources:  # --duplicates keep: a copy goes where its original went
        assignment.setdefault(source.key, assignment[unique[source.content_hash].key])
    plan: dict[str, list[tuple[SourceEpisode, str]]] = {s: [] for s in SPLITS}
    for source in sorted(sources, key=lambda s: s.key):
        split = assignment[source.key]
        prompt = assign_prompt(source.task, source.key, config.seed, split, config.holdout_prompts)
        plan[split].append((source, prompt.text))
    total = sum(len(s.data.phase) for s in sources)
    done = [0]

    def tick() -> None:
        done[0] += 1
        if on_progress is not None and done[0] % 10 == 0:
            on_progress(done[0], total)

    frame_shape = sources[0].frame_shape  # every episode's (collect checked it)
    _import_the_writer()  # LeRobot (seconds to import: only when writing), its version checked before any write
    from magvla_data.dataset.encoder import EncodeAhead

    with folder_output(out, replace=config.overwrite) as partial:
        encoding = partial / ".encoding"
        with EncodeAhead(config.fps, encoder_config(config), encoding) as ahead:
            videos = {  # every split's, in writing order: the next split's start while this one finishes
                split: [ahead.submit(_grid_frames(src), len(src.data.frame_indices)) for src, _ in plan[split]]
                for split in SPLITS
            }
            for split in SPLITS:
                episodes = [
                    (src, prompt, video) for (src, prompt), video in zip(plan[split], videos[split], strict=True)
                ]
                _write_split(partial, split, episodes, config, tick, frame_shape)
        shutil.rmtree(encoding, ignore_errors=True)
        summary = _write_side_files(partial, plan, config, notes, dropped, left_out, frame_shape)
    return summary


def _write_side_files(
    root: Path,
    plan: dict[str, list[tuple[SourceEpisode, str]]],
    config: BuildConfig,
    notes: list[str],
    dropped: list[dict[str, str]],
    left_out: list[dict[str, str]],
    frame_shape: tuple[int, int, int],
) -> dict[str, Any]:
    mapping = {}
    for split, episodes in plan.items():
        for i, (source, prompt) in enumerate(episodes):
            mapping[source.key] = {
                "split": split,
                "episode_index": i,
                "task": source.task,
                "prompt": prompt,
                "frames": int(len(source.data.phase)),
                "history_rows": int(source.data.history_rows),
                "labels": source.labels_source,
                "trim": list(source.trim) if source.trim else None,
                "content_hash": source.content_hash,
                "intervention": source.intervention,
            }
    counts = {s: len(plan[s]) for s in SPLITS}
    frames = {s: int(sum(len(src.data.phase) for src, _ in plan[s])) for s in SPLITS}
    history_rows = {s: int(sum(src.data.history_rows for src, _ in plan[s])) for s in SPLITS}
    tasks = {s: dict(sorted(Counter(src.task for src, _ in plan[s]).items())) for s in SPLITS}
    summary = {
        "episodes": counts,
        "frames": frames,
        "history_rows": history_rows,
        "history_s": config.history_s,
        "tasks": tasks,
        "ratio": list(config.ratio),
        "seed": config.seed,
        "fps": config.fps,
        "vcodec": config.vcodec,
        "gop": config.gop,
        "notes": notes,
        "dropped": dropped,
        "left_out": left_out,
        "selection": {"episodes": list(config.select), "exclude": list(config.exclude)},
        "duplicates": config.duplicates,
        "holdout_prompts": config.holdout_prompts,
        "interventions": {s: sum(src.intervention for src, _ in plan[s]) for s in SPLITS},
        "train_only": list(config.train_only),
    }
    (root / SPLIT_FILE).write_text(json.dumps({"summary": summary, "episodes": mapping}, indent=1))
    units = {
        STATE_KEY: "ticks (manipulator position, x_left y_left x_right y_right)",
        ACTION_KEY: f"ticks per {1 / config.fps:g} s step (next state - state)",
        "phase": "0 approach, 1 transport",
        "capture_time_s": "s since the episode's start (real capture time)",
        HISTORY_ONLY_KEY: "1: a row before a trimmed episode's kept span, history for the samples after it only",
        "um_per_tick": sorted({float(src.raw.meta.get("um_per_tick", 1.0)) for eps in plan.values() for src, _ in eps}),
        "position_unit": "tick",
    }
    for split in SPLITS:
        (root / split / "meta" / "magvla.json").write_text(
            json.dumps({"software_version": __version__, "units": units, "split": split}, indent=1)
        )
    used_prompts = sorted({p for eps in plan.values() for _, p in eps})
    n_interventions = sum(src.intervention for eps in plan.values() for src, _ in eps)
    height, width, channels = frame_shape
    lines = [
        front_matter(config.license).rstrip("\n"),
        "# magvla dataset",
        "",
        f"Built by magvla {__version__} from {sum(counts.values())} raw episodes; LeRobot v3 format, "
        f"{config.fps} Hz, video codec {config.vcodec} (key frame every {config.gop} frames).",
        "",
        "| split | episodes | frames | tasks |",
        "|---|---|---|---|",
        *[
            f"| {s} | {counts[s]} | {frames[s]} | {', '.join(f'{t}: {n}' for t, n in tasks[s].items())} |"
            for s in SPLITS
        ],
        "",
        f"Split {':'.join(map(str, config.ratio))} by episode, stratified by task, seed {config.seed}; "
        "`split.json` maps every source episode to its split.",
        "",
        *(
            [
                f"Interventions: {n_interventions} episodes of corrections recorded during rollouts (the operator's "
                "part after each takeover), all in train; the split above is drawn over the demonstrations.",
                "",
            ]
            if n_interventions
            else []
        ),
        f"Features: `observation.images.microscope` ({height}x{width}x{channels} video), `observation.state` "
        "(float32, 4: "
        f"{', '.join(STATE_NAMES)}; ticks), `action` (float32, 4: {', '.join(ACTION_NAMES)}; ticks per step), "
        "`phase` (0 approach, 1 transport), `capture_time_s` (real capture time), `history_only` (1 on the rows "
        "before a trimmed episode's kept span: history for the samples after them, not samples; "
        f"{sum(history_rows.values())} rows here, up to {config.history_s:g} s an episode), `task` (the prompt).",
        "",
        f"Prompts used ({len(used_prompts)} of {len(PROMPTS)}):",
        "",
        *[f"- {p}" for p in used_prompts],
        "",
    ]
    if notes:
        lines += ["Notes:", "", *[f"- {n}" for n in notes], ""]
    trims = [(src.key, src.trim) for eps in plan.values() for src, _ in eps if src.trim]
    if trims:
        lines += ["Trimmed (curation; seconds from the episode start):", ""]
        lines += [f"- {k}: kept {a:g}-{b:g} s" for k, (a, b) in sorted(trims)] + [""]
    if left_out:
        lines += ["Left out, and why:", "", *[f"- {d['episode']}: {d['reason']}" for d in left_out], ""]
    (root / "README.md").write_text("\n".join(lines))
    return summary


def load_split(ds_root: Path, split: str, delta_timestamps: dict[str, list[float]] | None = None) -> Any:
    """Open one split with LeRobot (offline, PyAV decoding: no torchcodec/FFmpeg requirement)."""
    quiet_lerobot()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(
        f"magvla/{split}", root=Path(ds_root) / split, delta_timestamps=delta_timestamps, video_backend="pyav"
    )
