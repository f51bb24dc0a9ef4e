"""Labelling whole sessions (``magvla label-phases``): which episodes, in what span, and the summary.

sessions or episode files ──► finished, not rejected episodes (curation), each with its kept span
    ──► label_file per episode (damaged ones named, not labelled) ──► summary: per episode, low confidence,
        and on simulated sessions the frame accuracy against the ground truth, overall and per task
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from magvla_data.errors import BadInput
from magvla_data.labels.labeller import LabelerConfig, label_file
from magvla_data.record.curation import Curation
from magvla_data.record.reader import DamagedEpisodeError
from magvla_data.record.session import FINISHED, Session


class LabelSelectionError(BadInput):
    """Nothing that can be labelled was given; the message names the path and the cause."""


Job = tuple[str, Path, int | None, tuple[float, float] | None]


def episode_jobs(paths: list[Path], sessions: list[Session], skipped: list[dict[str, str]]) -> list[Job]:
    """(key, episode file, manifest frame count, kept span) to label; every session touched is locked into
    ``sessions``; rejected episodes (curation) go to ``skipped``."""
    out: list[Job] = []

    def session_at(root: Path) -> Session:
        session = Session.open(root, create=False, owner="magvla label-phases")
        sessions.append(session)
        return session

    for p in paths:
        if p.is_file() and p.suffix == ".mcap":
            if not (p.parent / "session.json").is_file():
                out.append((p.stem, p, None, None))
                continue
            session = session_at(p.parent)
            entry = next((e for e in session.episodes if e.file == p.name), None)
            if entry is None:
                raise LabelSelectionError(f"{p}: not an episode of the session in {p.parent} (not in its session.json)")
            if entry.status not in FINISHED:
                raise LabelSelectionError(
                    f"{p}: episode {entry.index} is {entry.status}; only finished episodes are labelled"
                )
            state = Curation.load(session.root).state(entry.index)
            if state.rejected:
                raise LabelSelectionError(
                    f"{p}: episode {entry.index} is rejected ({state.reason}); accept it to label it"
                )
            out.append((f"{p.parent.name}/{p.stem}", p, entry.frames, state.trim))
            continue
        if p.exists() and not p.is_dir():
            raise LabelSelectionError(f"{p}: not a recording session folder or an episode .mcap file")
        if not (p / "session.json").is_file():
            raise LabelSelectionError(f"{p}: not a recording session (no session.json) or an episode .mcap file")
        session = session_at(p)
        curation = Curation.load(session.root)
        for e in session.episodes:
            if e.status not in FINISHED:
                continue
            key, state = f"{p.name}/{Path(e.file).stem}", curation.state(e.index)
            if state.rejected:
                skipped.append({"episode": key, "reason": f"rejected: {state.reason}"})
                continue
            out.append((key, session.path_of(e), e.frames, state.trim))
    if not out:
        raise LabelSelectionError(f"no labelable episodes in {', '.join(map(str, paths))}")
    return out


def summarise(results: list[dict[str, Any]]) -> dict[str, Any]:
    summary: dict[str, Any] = {
        "episodes": results,
        "low_confidence": [r["episode"] for r in results if r["low_confidence"]],
    }
    with_gt = [r for r in results if r.get("ground_truth")]
    if with_gt:
        per_task: dict[str, list[float]] = defaultdict(list)
        frames: dict[str, list[int]] = defaultdict(list)
        for r in with_gt:
            per_task[r["task"]].append(r["ground_truth"]["frame_accuracy"])
            frames[r["task"]].append(r["frames"])

        def weighted(tasks: list[str]) -> float:
            acc = [a * f for t in tasks for a, f in zip(per_task[t], frames[t], strict=True)]
            return round(sum(acc) / sum(f for t in tasks for f in frames[t]), 5)

        summary["frame_accuracy"] = weighted(list(per_task))
        summary["frame_accuracy_per_task"] = {t: weighted([t]) for t in sorted(per_task)}
        errors = [
            r["ground_truth"]["switch_time_error_s"]
            for r in with_gt
            if r["ground_truth"]["switch_time_error_s"] is not None
        ]
        summary["switch_time_error_s"] = {
            "median": round(float(np.median(errors)), 4) if errors else None,
            "mean": round(float(np.mean(errors)), 4) if errors else None,
            "max": round(float(np.max(errors)), 4) if errors else None,
            "episodes": len(errors),
        }
    return summary


def label_sessions(
    paths: list[Path],
    config: LabelerConfig | None = None,
    on_start: Callable[[int], None] | None = None,
    on_episode: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Label every finished, not rejected episode of the sessions (or single episode files) in ``paths``.

    Each session is locked while it is labelled (a recorder holding it refuses this). Returns the summary:
    ``episodes`` (each one's labels without the per-frame list), ``low_confidence``, ``damaged`` (named, not
    labelled), ``skipped`` (rejected), and on simulated sessions the frame accuracy against the ground truth.
    ``on_start(count)`` is called once the episodes are known, ``on_episode()`` after each one.
    Raises LabelSelectionError when there is nothing to label or every episode is damaged.
    """
    sessions: list[Session] = []
    skipped: list[dict[str, str]] = []
    results: list[dict[str, Any]] = []
    damaged: list[dict[str, str]] = []
    try:
        jobs = episode_jobs(paths, sessions, skipped)
        if on_start is not None:
            on_start(len(jobs))
        for key, path, frames, trim in jobs:
            try:
                labels = label_file(path, config or LabelerConfig(), expected_frames=frames, trim=trim).to_json()
            except DamagedEpisodeError as exc:
                problem = str(exc).removeprefix(f"{path}: damaged: ")
                damaged.append({"episode": key, "file": str(path), "problem": problem})
            else:
                labels.pop("labels")
                results.append(labels | {"episode": key})
            if on_episode is not None:
                on_episode()
    finally:
        for session in sessions:
            session.close()
    if not results:
        raise LabelSelectionError(f"{damaged[0]['file']}: damaged, every episode is: {damaged[0]['problem']}")
    return summarise(results) | {"damaged": damaged, "skipped": skipped}
