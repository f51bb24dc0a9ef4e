"""``magvla label-phases``: automatic approach / transport labels."""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from cli.errors import UserError, user_errors
from cli.progress import progress_bar
from magvla_data.curation import Curation
from magvla_data.labels import LabelerConfig, label_file
from magvla_data.record.reader import DamagedEpisodeError
from magvla_data.record.session import FINISHED, Session

Job = tuple[str, Path, int | None, tuple[float, float] | None]


def _episode_files(paths: list[Path], sessions: list[Session], skipped: list[dict[str, str]]) -> list[Job]:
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
                raise UserError(f"{p}: not an episode of the session in {p.parent} (not in its session.json)")
            if entry.status not in FINISHED:
                raise UserError(f"{p}: episode {entry.index} is {entry.status}; only finished episodes are labelled")
            state = Curation.load(session.root).state(entry.index)
            if state.rejected:
                raise UserError(f"{p}: episode {entry.index} is rejected ({state.reason}); accept it to label it")
            out.append((f"{p.parent.name}/{p.stem}", p, entry.frames, state.trim))
            continue
        if p.exists() and not p.is_dir():
            raise UserError(f"{p}: not a recording session folder or an episode .mcap file")
        if not (p / "session.json").is_file():
            raise UserError(f"{p}: not a recording session (no session.json) or an episode .mcap file")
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
        raise UserError(f"no labelable episodes in {', '.join(map(str, paths))}")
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


@user_errors
def label_phases(
    raw: Annotated[list[Path], typer.Argument(help="Session folders (or episode .mcap files) to label.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON summary on stdout.")] = False,
) -> None:
    """Label every frame approach (0) or transport (1) from the cargo's motion in the video and the arm states.

    Writes episode_NNNNNN.labels.json next to each episode (the recording is never touched). A manual override,
    episode_NNNNNN.labels.override.json with {"ranges": [[first_frame, last_frame, phase], ...]}, takes
    precedence (its frame numbers count the recorded file's frames). Curation decisions are honoured: rejected
    episodes are skipped, trimmed ones labelled over their kept span only (magvla episodes). Episodes that fail
    their integrity check are named and left unlabelled; a session that is being recorded is refused. Episodes
    with low confidence are listed for review. On simulated sessions the summary includes the frame accuracy
    against the simulator's ground truth, overall and per task, and the switch-time error.

    Example: magvla label-phases RAW --json
    """
    sessions: list[Session] = []
    skipped: list[dict[str, str]] = []
    try:
        results, damaged = _label_all(_episode_files(raw, sessions, skipped))
    finally:
        for session in sessions:
            session.close()
    summary = summarise(results) | {"damaged": damaged, "skipped": skipped}
    if not results:
        raise UserError(f"{damaged[0]['file']}: damaged, every episode is: {damaged[0]['problem']}")
    for d in damaged:
        print(f"magvla: warning: {d['file']}: damaged, not labelled: {d['problem']}", file=sys.stderr)
    if as_json:
        print(json.dumps(summary))
        return
    table = Table(title="Phase labels")
    for col in ("episode", "task", "switch (s)", "confidence", "review", "accuracy vs sim", "switch error (s)"):
        table.add_column(col)
    for r in results:
        gt = r.get("ground_truth") or {}
        table.add_row(
            r["episode"],
            r["task"],
            "-" if r["switch_time_s"] is None else f"{r['switch_time_s']:.2f}",
            f"{r['confidence']:.2f}",
            "yes" if r["low_confidence"] else "",
            f"{gt['frame_accuracy']:.3f}" if gt else "",
            str(gt.get("switch_time_error_s", "")),
        )
    out = Console()
    out.print(table)
    if "frame_accuracy" in summary:
        print(
            f"frame accuracy {summary['frame_accuracy']:.4f}; per task {summary['frame_accuracy_per_task']}; "
            f"median switch-time error {summary['switch_time_error_s']['median']} s"
        )
    if summary["low_confidence"]:
        print("review: " + ", ".join(summary["low_confidence"]))
    for d in skipped:
        print(f"skipped: {d['episode']}: {d['reason']}")


def _label_all(episodes: list[Job]) -> tuple[list[dict[str, Any]], list[dict[str, str]]]:
    """Label each episode; damaged ones get no labels and are named on stderr (and returned)."""
    results, damaged = [], []
    console = Console(stderr=True)
    with progress_bar(console) as progress:
        bar = progress.add_task("labelling", total=len(episodes))
        for key, path, frames, trim in episodes:
            try:
                labels = label_file(path, LabelerConfig(), expected_frames=frames, trim=trim).to_json()
            except DamagedEpisodeError as exc:
                problem = str(exc).removeprefix(f"{path}: damaged: ")
                damaged.append({"episode": key, "file": str(path), "problem": problem})
                progress.advance(bar)
                continue
            labels.pop("labels")
            results.append(labels | {"episode": key})
            progress.advance(bar)
    return results, damaged
