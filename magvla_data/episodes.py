"""One row per recorded episode: what the recorder, the integrity check, the labeller and the curator say.

    session.json ─┐
    episode file ─┼─► read_checked (CRCs, frame counts) ─► status (damaged wins), content hash ─► duplicate_of
    labels.json  ─┤
    curation.json ┘─► rejected / trim (rejected wins over every recorded status)

``episode_rows`` reads every finished episode in full (the integrity check needs it), over all cores; ``quick``
skips the check and the hash and reads only the manifest and the side files. Its steps (``manifest_rows``,
``check_episode`` + ``apply_check``, ``finish_rows``) are public for ``magvla review``, which checks in the
background and shows the rows meanwhile.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from magvla_data.contract import STALL_S
from magvla_data.labels import sidecar_path, span_of
from magvla_data.pool import process_pool
from magvla_data.record.curation import Curation, content_hash
from magvla_data.record.reader import DamagedEpisodeError, read_checked
from magvla_data.record.session import FINISHED, Session

COLUMNS = (
    "index",
    "task",
    "operator",
    "seed",
    "status",
    "frames",
    "duration_s",
    "dropped_frames",
    "camera_stalls",
    "stalls",
    "label_confidence",
    "switch_time_s",
    "trim",
    "reject_reason",
    "intervention",
    "duplicate_of",
)


def check_episode(path: str, frames: int, status: str) -> dict[str, Any]:
    """Integrity check and content hash of one episode (runs in a worker process)."""
    try:
        raw = read_checked(Path(path), frames, status)
    except DamagedEpisodeError as exc:
        return {"problems": [str(exc).removeprefix(f"{path}: ").removeprefix("damaged: ")]}
    end = raw.end or {}
    return {
        "problems": [],
        "content_hash": content_hash(raw),
        "dropped_frames": end.get("dropped_frames"),
        "camera_stalls": end.get("camera_stalls"),
        "stalls": end.get("stalls"),
        "intervention": bool(raw.meta.get("intervention", False)),
        "operator": raw.meta.get("operator"),
    }


def _labels(path: Path) -> dict[str, Any]:
    sidecar = sidecar_path(path)
    if not sidecar.is_file():
        return {"labels": "none"}
    try:
        data = json.loads(sidecar.read_text())
        return {
            "labels": str(data.get("source", "auto")),
            "label_confidence": data.get("confidence"),
            "low_confidence": bool(data.get("low_confidence", False)),
            "switch_time_s": data.get("switch_time_s"),
            "labels_span": data.get("span"),
        }
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        return {"labels": "damaged"}


def episode_rows(
    roots: list[Path], quick: bool = False, on_episode: Callable[[], None] | None = None
) -> list[dict[str, Any]]:
    """Rows of every episode of the sessions at ``roots``, in session order then index order.

    ``duplicate_of`` names the first episode (over all the sessions given) with the same content hash.
    Raises SessionError / CurationError (one line naming the file) for a session that cannot be read.
    """
    rows = manifest_rows(roots)
    jobs = [(i, check_args(row)) for i, row in enumerate(rows) if not quick and needs_check(row)]
    if quick:
        for row in rows:
            if needs_check(row) and not Path(row["file"]).exists():
                row["problems"] = [f"missing (the manifest lists it as {row['status']}, {row['frames']} frames)"]
    _run_checks(rows, jobs, on_episode)
    return finish_rows(rows)


def manifest_rows(roots: list[Path]) -> list[dict[str, Any]]:
    """The rows as the manifests, the labels and the curation say, before any episode file is read."""
    rows: list[dict[str, Any]] = []
    for root in roots:
        session = Session.open(Path(root), create=False)
        curation = Curation.load(session.root)
        for e in session.episodes:
            state = curation.state(e.index)
            path = session.path_of(e)
            row: dict[str, Any] = {
                "session": str(root),
                "key": f"{Path(root).resolve().name}/{Path(e.file).stem}",
                "index": e.index,
                "file": str(path),
                "task": e.task,
                "operator": e.operator,
                "seed": e.seed,
                "status": e.status,
                "recorded_status": e.status,
                "reason": e.reason,
                "frames": e.frames,
                "duration_s": round(e.duration_s, 3),
                "dropped_frames": None,
                "camera_stalls": None,
                "stalls": None,
                "label_confidence": None,
                "low_confidence": None,
                "switch_time_s": None,
                "labels": "none",
                "trim": list(state.trim) if state.trim else None,
                "reject_reason": state.reason if state.rejected else None,
                "decided_at": state.decided_at,
                "intervention": False,
                "duplicate_of": None,
                "content_hash": None,
                "problems": [],
                "checked": False,
            }
            if e.status == "recording" and session.live_owner:
                row["reason"] = f"being recorded by {session.live_owner}"
            if e.status in FINISHED:
                row |= _labels(path)
                span = row.pop("labels_span", None)
                labelled_under = None if not isinstance(span, dict) else {k: span.get(k) for k in ("start_s", "end_s")}
                if row["labels"] not in ("none", "damaged") and labelled_under != span_of(state.trim):
                    row["labels"] = "stale (the trim changed; run label-phases)"
            rows.append(row)
    return rows


def needs_check(row: dict[str, Any]) -> bool:
    """Whether the row's episode is finished, so its file can be checked in full."""
    return row["recorded_status"] in FINISHED


def check_args(row: dict[str, Any]) -> tuple[str, int, str]:
    """The arguments of ``check_episode`` for a row."""
    return row["file"], row["frames"], row["recorded_status"]


def apply_check(row: dict[str, Any], result: dict[str, Any]) -> None:
    """Merge what ``check_episode`` found into the row."""
    result = dict(result)
    operator = result.pop("operator", None)
    row |= result | {"checked": True}
    if row["operator"] is None:
        row["operator"] = operator


def finish_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Statuses that override the recorded one (damaged, rejected) and ``duplicate_of``, over all the rows."""
    first_of: dict[str, str] = {}
    for row in rows:
        if row["problems"]:
            row["status"] = "damaged"
        if row["reject_reason"] is not None:
            row["status"] = "rejected"
        digest = row["content_hash"]
        if digest is not None:
            row["duplicate_of"] = first_of.setdefault(digest, row["key"])
            if row["duplicate_of"] == row["key"]:
                row["duplicate_of"] = None
    return rows


def _run_checks(
    rows: list[dict[str, Any]], jobs: list[tuple[int, tuple[str, int, str]]], on_episode: Callable[[], None] | None
) -> None:
    workers = min(len(jobs) // 2, os.cpu_count() or 1)  # a worker pays ~1 s to start: worth it from 4 episodes
    if workers <= 1:
        results = []
        for _, args in jobs:
            results.append(check_episode(*args))
            if on_episode:
                on_episode()
    else:
        with process_pool(workers) as pool:
            futures = [pool.submit(check_episode, *args) for _, args in jobs]
            results = []
            for f in futures:
                results.append(f.result())
                if on_episode:
                    on_episode()
    for (i, _), result in zip(jobs, results, strict=True):
        apply_check(rows[i], result)


def flags(row: dict[str, Any]) -> list[str]:
    """Why an episode needs a look (empty when it does not)."""
    out = []
    if row["status"] == "damaged":
        out.append("damaged: " + "; ".join(row["problems"]))
    if row["status"] == "rejected":
        out.append(f"rejected: {row['reject_reason']}")
    if row["recorded_status"] in ("aborted", "recovered", "timeout", "recording"):
        out.append(f"{row['recorded_status']}" + (f": {row['reason']}" if row.get("reason") else ""))
    if row.get("low_confidence"):
        out.append(f"low label confidence ({row['label_confidence']})")
    if row["recorded_status"] != "aborted" and str(row.get("labels")) in ("none", "damaged"):
        out.append(f"labels: {row['labels']}")
    if str(row.get("labels", "")).startswith("stale"):
        out.append("labels older than the trim")
    if row.get("dropped_frames"):
        out.append(f"{row['dropped_frames']} dropped frame(s)")
    if row.get("camera_stalls"):
        out.append(f"{row['camera_stalls']} camera stall(s)")
    if row.get("stalls"):
        out.append(f"{row['stalls']} recorder stall(s) (no stream recorded for > {STALL_S:g} s)")
    if row.get("duplicate_of"):
        out.append(f"duplicate of {row['duplicate_of']}")
    if row.get("intervention"):
        out.append("intervention (a correction)")
    return out
