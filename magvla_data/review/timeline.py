"""What a curator looks at for one episode, as numbers: the arms' paths on the image, the phases over time, the
speed profile, the stalls and dropped frames. ``magvla report`` draws it into a PNG strip; ``magvla review`` sends
it to the page as JSON.

Times are seconds from the episode start (``start_host_ns``). The arms' paths are in image pixels where the rig
config says where a manipulator tick lands in the image (the simulator's mount origins, tick size and pixel
size), else in ticks (``calibrated`` False).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np

from magvla_data.contract import ARMS
from magvla_data.labels import ground_truth_phase, override_path, sidecar_path
from magvla_data.record.curation import trimmed
from magvla_data.record.reader import RawEpisode

MAX_POINTS = 1500  # a series sent to the page is thinned to at most this many points
SPEED_WINDOW = 9  # manipulator reports in the speed profile's moving average


def episode_start_ns(episode: RawEpisode) -> int:
    return int(episode.meta.get("start_host_ns", 0) or 0)


def frame_times_s(episode: RawEpisode) -> np.ndarray:
    """(frames,) capture time of each frame, s from the episode start."""
    return (np.array([f.host_ns for f in episode.frames], dtype=np.int64) - episode_start_ns(episode)) / 1e9


def tick_to_px(meta: dict[str, Any]) -> Callable[[int, np.ndarray], np.ndarray] | None:
    """arm, (N, 2) ticks -> (N, 2) image pixels, where the rig config calibrates it; else None."""
    rig = meta.get("rig_config") or {}
    try:
        origin = np.asarray(rig["mount_origin_um"], dtype=float)
        um_per_tick = float(rig["manipulator"]["um_per_tick"])
        um_per_px = float((rig.get("render") or rig.get("camera") or {})["um_per_px"])
    except (KeyError, TypeError, ValueError):
        return None
    if origin.shape != (2, 2):
        return None
    return lambda arm, ticks: (origin[arm] + ticks * um_per_tick) / um_per_px


def arm_paths(episode: RawEpisode) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], bool]:
    """Per arm (report times (N,) s, positions (N, 2) in pixels or ticks), and whether they are in pixels."""
    to_px = tick_to_px(episode.meta)
    start = episode_start_ns(episode)
    out = {}
    for i, arm in enumerate(ARMS):
        reports = episode.topics.get(f"/manipulator/{arm}", [])
        if not reports:
            continue
        t_s = (np.array([r["host_ns"] for r in reports], dtype=np.int64) - start) / 1e9
        xy = np.array([r["position_ticks"][:2] for r in reports], dtype=float)
        out[arm] = (t_s, to_px(i, xy) if to_px is not None else xy)
    return out, to_px is not None


def speed_profile(episode: RawEpisode) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per arm (times (N-1,) s, speed (N-1,) um/s), a moving average over ``SPEED_WINDOW`` reports."""
    um_per_tick = float(episode.meta.get("um_per_tick") or 1.0)
    start = episode_start_ns(episode)
    out = {}
    for arm in ARMS:
        reports = episode.topics.get(f"/manipulator/{arm}", [])
        if len(reports) < 3:
            continue
        t = (np.array([r["host_ns"] for r in reports], dtype=np.int64) - start) / 1e9
        xy = np.array([r["position_ticks"][:2] for r in reports], dtype=float) * um_per_tick
        v = np.linalg.norm(np.diff(xy, axis=0), axis=1) / np.maximum(np.diff(t), 1e-6)
        k = min(SPEED_WINDOW, len(v))
        out[arm] = (t[1:], np.convolve(v, np.ones(k) / k, mode="same"))
    return out


def label_series(episode: RawEpisode, trim: tuple[float, float] | None) -> dict[str, Any] | None:
    """The labels sidecar as (frame times s, phases) over the frames it labelled, with its confidence; None when
    the episode has no readable labels."""
    try:
        data = json.loads(sidecar_path(episode.path).read_text())
        values = np.asarray(data["labels"], dtype=float)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    kept, _ = trimmed(episode, trim if isinstance(data.get("span"), dict) else None)
    t_s = (np.array([f.host_ns for f in kept.frames], dtype=np.int64) - episode_start_ns(episode)) / 1e9
    if len(t_s) != len(values):
        return None
    return {
        "t_s": t_s,
        "phase": values,
        "confidence": data.get("confidence"),
        "low_confidence": bool(data.get("low_confidence", False)),
        "source": data.get("source"),
        "switch_time_s": data.get("switch_time_s"),
    }


def marks(episode: RawEpisode) -> list[dict[str, Any]]:
    """Stalls (``/events``) and dropped frames (gaps in the camera's sequence numbers) on the timeline."""
    start = episode_start_ns(episode)
    out: list[dict[str, Any]] = []
    for event in episode.topics.get("/events", []):
        kind = str(event.get("kind", ""))
        if "stall" not in kind:
            continue
        detail = event.get("detail") or {}
        t_s = (int(event["host_ns"]) - start) / 1e9
        duration = detail.get("duration_s")
        if duration is None and detail.get("since_ns"):
            duration = (int(event["host_ns"]) - int(detail["since_ns"])) / 1e9
        duration = float(duration) if isinstance(duration, int | float) else 0.0
        out.append({"kind": kind, "t_s": round(t_s - duration, 3), "duration_s": round(duration, 3)})
    seqs = np.array([f.seq for f in episode.frames], dtype=np.int64)
    times = frame_times_s(episode)
    for i in np.flatnonzero(np.diff(seqs) > 1) + 1:
        out.append(
            {"kind": "dropped_frames", "t_s": round(float(times[i]), 3), "count": int(seqs[i] - seqs[i - 1] - 1)}
        )
    return sorted(out, key=lambda m: m["t_s"])


def override_switch_s(episode: RawEpisode, frame_s: np.ndarray) -> float | None:
    """Where the episode's label override puts the switch (s), if it has one that names a switch frame."""
    try:
        ranges = json.loads(override_path(episode.path).read_text())["ranges"]
        first = next(r[0] for r in ranges if r[2] == 1)
        return round(float(frame_s[first]), 4)
    except (OSError, ValueError, KeyError, TypeError, IndexError, StopIteration):
        return None


def _thin(*series: np.ndarray) -> list[list[float]]:
    n = len(series[0])
    idx = np.unique(np.linspace(0, n - 1, min(n, MAX_POINTS)).round().astype(int)) if n else np.arange(0)
    return [np.round(s[idx], 3).tolist() for s in series]


def timeline(episode: RawEpisode, row: dict[str, Any]) -> dict[str, Any]:
    """Everything the review page draws for one episode (``row`` is its ``magvla episodes`` row), JSON-ready."""
    frame_s = frame_times_s(episode)
    trim = tuple(row["trim"]) if row.get("trim") else None
    paths, calibrated = arm_paths(episode)
    labels = label_series(episode, trim)  # type: ignore[arg-type]
    gt = ground_truth_phase(episode) if episode.frames else None
    speed = speed_profile(episode)
    end_s = float(frame_s[-1]) if len(frame_s) else float(row.get("duration_s") or 0.0)
    out: dict[str, Any] = {
        "frames": len(frame_s),
        "frame_s": np.round(frame_s, 4).tolist(),
        "duration_s": round(max(end_s, float(row.get("duration_s") or 0.0)), 3),
        "paths": {arm: dict(zip(("t_s", "xy"), _thin(t, xy), strict=True)) for arm, (t, xy) in paths.items()},
        "paths_in_pixels": calibrated,
        "speed": {arm: dict(zip(("t_s", "um_s"), _thin(t, v), strict=True)) for arm, (t, v) in speed.items()},
        "labels": None,
        "ground_truth": None if gt is None else _phase_changes(frame_s, gt),
        "override_switch_s": override_switch_s(episode, frame_s),
        "trim": list(trim) if trim else None,
        "marks": marks(episode),
    }
    if labels is not None:
        out["labels"] = {k: v for k, v in labels.items() if k not in ("t_s", "phase")}
        out["labels"]["changes"] = _phase_changes(labels["t_s"], labels["phase"])
    return out


def _phase_changes(t_s: np.ndarray, phase: np.ndarray) -> list[list[float]]:
    """A phase series as [[t_s, phase], ...] at each change (the first frame included)."""
    if not len(phase):
        return []
    idx = np.concatenate([[0], np.flatnonzero(np.diff(phase) != 0) + 1])
    return [[round(float(t_s[i]), 4), int(phase[i])] for i in idx]
