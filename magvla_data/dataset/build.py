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

The rooms: ``config`` (BuildConfig, the error), ``collect`` (what goes in), ``write`` (the splits through LeRobot),
``card`` (split.json, README.md, meta/magvla.json, the summary), ``lerobot_compat`` (LeRobot's internals); this
module puts them in order.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from magvla_data.atomic import OutputLock, folder_output
from magvla_data.contract import SPLIT_FILE
from magvla_data.dataset.card import write_side_files
from magvla_data.dataset.collect import SourceEpisode, collect
from magvla_data.dataset.config import BuildConfig, DatasetBuildError
from magvla_data.dataset.split import SPLITS, stratified_split
from magvla_data.dataset.write import encoder_config, grid_frames, import_the_writer, quiet_lerobot, write_split
from magvla_data.prompts import assign_prompt

__all__ = ["BuildConfig", "DatasetBuildError", "build_dataset", "load_split"]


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

    recorded = sources[0].frame_shape  # every episode's (collect checked it)
    frame_shape = config.stored_shape(recorded)
    if frame_shape[0] > recorded[0] or frame_shape[1] > recorded[1]:
        raise DatasetBuildError(
            f"--image-width/--image-height: {frame_shape[1]}x{frame_shape[0]} px is larger than {sources[0].key}'s "
            f"recorded {recorded[1]}x{recorded[0]} px frames (the build only makes frames smaller)"
        )
    import_the_writer()  # LeRobot (seconds to import: only when writing), its version checked before any write
    from magvla_data.dataset.encoder import EncodeAhead

    with folder_output(out, replace=config.overwrite) as partial:
        encoding = partial / ".encoding"
        with EncodeAhead(config.fps, encoder_config(config), encoding) as ahead:
            videos = {  # every split's, in writing order: the next split's start while this one finishes
                split: [
                    ahead.submit(grid_frames(src, frame_shape), len(src.data.frame_indices)) for src, _ in plan[split]
                ]
                for split in SPLITS
            }
            for split in SPLITS:
                episodes = [
                    (src, prompt, video) for (src, prompt), video in zip(plan[split], videos[split], strict=True)
                ]
                write_split(partial, split, episodes, config, tick, frame_shape)
        shutil.rmtree(encoding, ignore_errors=True)
        summary = write_side_files(partial, plan, config, notes, dropped, left_out, frame_shape)
    return summary


def load_split(ds_root: Path, split: str, delta_timestamps: dict[str, list[float]] | None = None) -> Any:
    """Open one split with LeRobot (offline, PyAV decoding: no torchcodec/FFmpeg requirement)."""
    quiet_lerobot()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(
        f"magvla/{split}", root=Path(ds_root) / split, delta_timestamps=delta_timestamps, video_backend="pyav"
    )
