"""One row per recorded episode: what the recorder, the integrity check, the labeller and the curator say.

    session.json ─┐
    episode file ─┼─► read_checked (CRCs, frame counts) ─► status (damaged wins), content hash ─► duplicate_of
    labels.json  ─┤
    curation.json ┘─► rejected / trim (rejected wins over every recorded status)

``episode_rows`` reads every finished episode in full (the integrity check needs it), over all cores; ``quick``
skips the check and the hash and reads only the manifest and the side files.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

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


def _check(path: str, frames: int, status: str) -> dict[str, Any]:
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
    rows: list[dict[str, Any]] = []
    jobs: list[tuple[int, tuple[str, int, str]]] = []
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
                if quick:
                    if not path.exists():
                        row["problems"] = [f"missing (the manifest lists it as {e.status}, {e.frames} frames)"]
                else:
                    jobs.append((len(rows), (str(path), e.frames, e.status)))
            rows.append(row)
    _run_checks(rows, jobs, on_episode)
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
            results.append(_check(*args))
            if on_episode:
                on_episode()
    else:
        with process_pool(workers) as pool:
            futures = [pool.submit(_check, *args) for _, args in jobs]
            results = []
            for f in futures:
                results.append(f.result())
                if on_episode:
                    on_episode()
    for (i, _), result in zip(jobs, results, strict=True):
        operator = result.pop("operator", None)
        rows[i] |= result | {"checked": True}
        if rows[i]["operator"] is None:
            rows[i]["operator"] = operator
