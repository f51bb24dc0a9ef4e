"""Automatic approach (0) / transport (1) labels for every camera frame of a raw episode, from motion cues.

    microscope video ──► find the cargo (Hough circle in the first frame) ──► track it (normalised template
                         matching, sub-pixel) ──► cargo displacement d(t) in um
    arm states       ──► speeds of both manipulators and of the magnet pair's separation ──► "arms driving"

The phase switches when the robot has engaged the cargo and the cargo moves with it: the first time d(t) passes
``move_um`` AND keeps growing by ``sustain_um`` within ``sustain_s`` (a bump during the approach does not count),
but no earlier than ``hold_s`` after the cargo's motion began (``onset_um``). The arm states check the result:
the arms must be driving in the second after the switch and the track must be good up to the frame that
confirmed the switch (where the labels depend on it), else the episode's confidence drops and it is listed for
review. Phases are monotonic: approach, then transport.

Labels live next to the recording, never inside it: ``episode_NNNNNN.labels.json`` (written atomically).
A manual override ``episode_NNNNNN.labels.override.json`` takes precedence over the automatic labels::

    {"ranges": [[0, 311, 0], [312, -1, 1]]}      # [first_frame, last_frame (inclusive, -1 = end), phase]
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from magvla_data.atomic import write_atomic
from magvla_data.contract import ARMS
from magvla_data.curation import trimmed
from magvla_data.record.reader import DamagedEpisodeError, FrameRecord, RawEpisode, RawEpisodeError, read_episode

LABELS_VERSION = 1


@dataclass(frozen=True)
class LabelerConfig:
    """Thresholds of the phase labeller.

    Args:
        um_per_px: Image scale, used when the recording does not say (the simulator records its own).
        cargo_radius_um: (min, max) radius of the cargo searched in the first frame, um.
        move_um: Cargo displacement that marks transport, um.
        onset_um: Displacement at which the cargo's motion counts as begun, um.
        hold_s: The switch comes at least this long after the onset (engagement takes time), s.
        sustain_s: Window in which the displacement must keep growing, s.
        sustain_um: ...by this much, um.
        arm_speed_ticks_s: A manipulator moving faster than this counts as driving, ticks/s.
        min_track_score: Template-match score at which the track counts as lost (confidence 0); the confidence
            reaches 1 at ``good_track_score``. Matches stay near 0.45-0.6 while the robot pushes (it covers part of
            the template and the channel behind the cargo changes), far above a lost track (~0.1-0.2).
        good_track_score: 1st-percentile score that counts as a sound track.
        max_step_um: Largest plausible cargo motion between two frames, um (a bigger jump means a lost track).
        low_confidence: Episodes below this confidence are listed for review.
    """

    um_per_px: float = 5.0
    cargo_radius_um: tuple[float, float] = (120.0, 320.0)
    move_um: float = 40.0
    onset_um: float = 8.0
    hold_s: float = 0.3
    sustain_s: float = 1.0
    sustain_um: float = 60.0
    arm_speed_ticks_s: float = 30.0
    min_track_score: float = 0.25
    good_track_score: float = 0.4
    max_step_um: float = 80.0
    low_confidence: float = 0.6

    def __post_init__(self) -> None:
        if not self.um_per_px > 0:
            raise ValueError(f"LabelerConfig.um_per_px must be > 0, got {self.um_per_px!r}")
        lo, hi = self.cargo_radius_um
        if not 0 < lo < hi:
            raise ValueError("LabelerConfig.cargo_radius_um must be an increasing (min, max) pair > 0")
        if not 0 < self.onset_um < self.move_um:
            raise ValueError("LabelerConfig.onset_um must be > 0 and below move_um")
        for f in ("hold_s", "sustain_s", "sustain_um", "arm_speed_ticks_s"):
            if getattr(self, f) < 0:
                raise ValueError(f"LabelerConfig.{f} must be >= 0")
        if not 0 <= self.low_confidence <= 1 or not 0 <= self.min_track_score < self.good_track_score <= 1:
            raise ValueError(
                "LabelerConfig needs 0 <= min_track_score < good_track_score <= 1, low_confidence in [0, 1]"
            )
        if not self.max_step_um > 0:
            raise ValueError("LabelerConfig.max_step_um must be > 0")


@dataclass
class EpisodeLabels:
    """The labels of one episode (what the sidecar holds)."""

    episode: str
    task: str
    frames: int
    labels: list[int]
    switch_frame: int | None
    switch_time_s: float | None
    confidence: float
    low_confidence: bool
    source: str  # "auto" or "auto+override"
    cues: dict[str, Any] = field(default_factory=dict)
    ground_truth: dict[str, Any] | None = None
    span: dict[str, Any] | None = None  # the kept span labelled (a trim): start_s, end_s, first_frame; None = all

    def to_json(self) -> dict[str, Any]:
        return {"format_version": LABELS_VERSION} | asdict(self)


def sidecar_path(episode_path: Path) -> Path:
    return episode_path.with_suffix(".labels.json")


def override_path(episode_path: Path) -> Path:
    return episode_path.with_suffix(".labels.override.json")


# -- video cue ---------------------------------------------------------------------------------------------------
_SCALE = 2  # track on half-resolution grey frames (JPEG can decode straight to that)


def _grey(frame: FrameRecord) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(frame.jpeg, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_2)
    if img is None:
        raise ValueError(f"frame {frame.seq}: not a decodable JPEG")
    return img


def _find_cargo(grey: np.ndarray, radius_px: tuple[float, float]) -> tuple[np.ndarray, float] | None:
    blurred = cv2.GaussianBlur(grey, (0, 0), 1.5)
    circles = cv2.HoughCircles(
        blurred,
        cv2.HOUGH_GRADIENT,
        dp=1.0,
        minDist=radius_px[0] * 2,
        param1=80,
        param2=25,
        minRadius=int(radius_px[0]),
        maxRadius=int(np.ceil(radius_px[1])),
    )
    if circles is None:
        return None
    x, y, r = circles[0][0]
    return np.array([x, y], dtype=float), float(r)


def _subpixel(scores: np.ndarray, loc: tuple[int, int]) -> np.ndarray:
    x, y = loc
    offset = np.zeros(2)
    for axis, (i, j) in enumerate(((x, y), (y, x))):
        line = scores[j, :] if axis == 0 else scores[:, j]
        if 0 < i < len(line) - 1:
            a, b, c = line[i - 1], line[i], line[i + 1]
            denom = a - 2 * b + c
            if abs(denom) > 1e-9:
                offset[axis] = 0.5 * (a - c) / denom
    return np.array([x, y], dtype=float) + offset


def track_cargo(frames: list[FrameRecord], radius_px: tuple[float, float]) -> tuple[np.ndarray, np.ndarray] | None:
    """Cargo centre per frame (N, 2) in half-resolution pixels and the match score (N,), or None if not found."""
    first = _grey(frames[0])
    found = _find_cargo(first, (radius_px[0] / _SCALE, radius_px[1] / _SCALE))
    if found is None:
        return None
    centre, r = found
    half = int(np.ceil(r * 1.3))
    h, w = first.shape
    x0, y0 = int(round(centre[0])), int(round(centre[1]))
    if x0 - half < 0 or y0 - half < 0 or x0 + half >= w or y0 + half >= h:
        return None
    template = first[y0 - half : y0 + half + 1, x0 - half : x0 + half + 1]
    search = half + 12  # the cargo moves < 12 half-pixels (120 um) between frames
    positions = np.zeros((len(frames), 2))
    scores = np.zeros(len(frames))
    positions[0], scores[0] = centre, 1.0
    pos = centre.copy()
    for i in range(1, len(frames)):
        grey = _grey(frames[i])
        cx, cy = int(round(pos[0])), int(round(pos[1]))
        xa, ya = max(cx - search, 0), max(cy - search, 0)
        xb, yb = min(cx + search + 1, w), min(cy + search + 1, h)
        window = grey[ya:yb, xa:xb]
        if window.shape[0] <= template.shape[0] or window.shape[1] <= template.shape[1]:
            positions[i:], scores[i:] = pos, 0.0
            break
        result = cv2.matchTemplate(window, template, cv2.TM_CCOEFF_NORMED)
        _, best, _, loc = cv2.minMaxLoc(result)
        pos = _subpixel(result, (int(loc[0]), int(loc[1]))) + np.array([xa + half, ya + half])
        positions[i], scores[i] = pos, best
    return positions, scores


# -- arm cue -----------------------------------------------------------------------------------------------------
def arm_speeds(episode: RawEpisode, frame_s: np.ndarray) -> np.ndarray:
    """Largest manipulator speed (ticks/s) at each frame time, from the native-rate position reports."""
    start = episode.meta["start_host_ns"]
    speeds = []
    for arm in ARMS:
        reports = episode.topics.get(f"/manipulator/{arm}", [])
        if len(reports) < 2:
            speeds.append(np.zeros_like(frame_s))
            continue
        t = (np.array([r["host_ns"] for r in reports]) - start) / 1e9
        xy = np.array([r["position_ticks"][:2] for r in reports], dtype=float)
        v = np.linalg.norm(np.diff(xy, axis=0), axis=1) / np.maximum(np.diff(t), 1e-6)
        speeds.append(np.interp(frame_s, t[1:], v))
    return np.maximum(speeds[0], speeds[1])


# -- ground truth (simulated sessions) ---------------------------------------------------------------------------
def ground_truth_phase(episode: RawEpisode) -> np.ndarray | None:
    """The simulator's phase at each frame's capture time, or None for real sessions."""
    gt = episode.topics.get("/sim/ground_truth")
    if not gt:
        return None
    t = np.array([g["host_ns"] for g in gt])
    phase = np.array([g["phase"] for g in gt])
    frame_t = np.array([f.host_ns for f in episode.frames])
    idx = np.clip(np.searchsorted(t, frame_t, side="right") - 1, 0, len(t) - 1)
    return phase[idx]


# -- labelling ---------------------------------------------------------------------------------------------------
def _um_per_px(episode: RawEpisode, config: LabelerConfig) -> float:
    rig = episode.meta.get("rig_config") or {}
    render = rig.get("render") if isinstance(rig, dict) else None
    camera = rig.get("camera") if isinstance(rig, dict) else None
    for section in (render, camera):
        if isinstance(section, dict) and section.get("um_per_px"):
            return float(section["um_per_px"])
    return config.um_per_px


def label_episode(episode: RawEpisode, config: LabelerConfig | None = None) -> EpisodeLabels:
    """Automatic labels of one episode (overrides not applied)."""
    cfg = config or LabelerConfig()
    n = len(episode.frames)
    if n == 0:
        raise ValueError(f"{episode.path}: the episode has no camera frames")
    um_per_px = _um_per_px(episode, cfg)
    start = episode.meta["start_host_ns"]
    frame_s = (np.array([f.host_ns for f in episode.frames]) - start) / 1e9
    radius_px = (cfg.cargo_radius_um[0] / um_per_px, cfg.cargo_radius_um[1] / um_per_px)
    track = track_cargo(episode.frames, radius_px)
    arms = arm_speeds(episode, frame_s)
    cues: dict[str, Any] = {"um_per_px": um_per_px}
    switch: int | None = None
    confidence = 0.0
    if track is None:
        cues["cargo_found"] = False
    else:
        positions, scores = track
        d_um = np.linalg.norm(positions - positions[0], axis=1) * _SCALE * um_per_px
        decided = n  # frames the decision rests on: all of them, unless a switch is confirmed earlier
        for i in np.flatnonzero(d_um >= cfg.move_um):
            later = np.flatnonzero((frame_s > frame_s[i]) & (frame_s <= frame_s[i] + cfg.sustain_s))
            reached_end = frame_s[-1] - frame_s[i] < cfg.sustain_s
            if reached_end or (len(later) and d_um[later].max() >= d_um[i] + cfg.sustain_um):
                below = np.flatnonzero(d_um[: i + 1] <= cfg.onset_um)
                onset = int(below[-1]) if len(below) else 0
                t_switch = max(frame_s[i], frame_s[onset] + cfg.hold_s)
                switch = int(np.searchsorted(frame_s, t_switch - 1e-9))
                decided = max(switch, int(np.searchsorted(frame_s, frame_s[i] + cfg.sustain_s, side="right"))) + 1
                cues["onset_time_s"] = round(float(frame_s[onset]), 3)
                break
        # The track is judged where the labels depend on it: up to the frame that confirmed the switch. Later in
        # the transport the robot covers the cargo and the track may wander; that changes no label (it used to
        # flag correctly labelled episodes with confidence 0).
        decided = min(decided, n)
        score = float(np.percentile(scores[:decided], 1))
        steps = np.linalg.norm(np.diff(positions[:decided], axis=0), axis=1)
        max_step = float(steps.max(initial=0.0)) * _SCALE * um_per_px
        cues |= {
            "cargo_found": True,
            "track_score_p1": round(score, 3),
            "max_step_um": round(max_step, 1),
            "cargo_travel_um": round(float(d_um.max()), 1),
            "track_checked_until_s": round(float(frame_s[decided - 1]), 3),
        }
        span = cfg.good_track_score - cfg.min_track_score
        track_term = float(np.clip((score - cfg.min_track_score) / span, 0, 1))
        if max_step > cfg.max_step_um:
            track_term = 0.0
        if switch is None:
            # no transport seen: confident when the cargo never moved at all
            confidence = track_term * (1.0 if d_um.max() < cfg.onset_um * 2 else 0.5)
        else:
            after = (frame_s >= frame_s[switch]) & (frame_s <= frame_s[switch] + 1.0)
            driving = float(np.mean(arms[after] > cfg.arm_speed_ticks_s)) if after.any() else 0.0
            cues["arms_driving_after_switch"] = round(driving, 3)
            confidence = min(track_term, driving)
    labels = [0] * n if switch is None else [0] * switch + [1] * (n - switch)
    return EpisodeLabels(
        episode=episode.path.name,
        task=str(episode.meta.get("task")),
        frames=n,
        labels=labels,
        switch_frame=switch,
        switch_time_s=None if switch is None else round(float(frame_s[switch]), 4),
        confidence=round(confidence, 3),
        low_confidence=confidence < cfg.low_confidence,
        source="auto",
        cues=cues,
    )


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _override_labels(data: Any, frames: int) -> list[int] | str:
    """The override's labels over ``frames`` frames (None where it says nothing), or what is wrong with it."""
    if not isinstance(data, dict) or not isinstance(data.get("ranges"), list) or not data["ranges"]:
        return 'needs a non-empty list under "ranges"'
    out: list[int] = []
    previous_last = -1
    for r in data["ranges"]:
        if not (isinstance(r, list) and len(r) == 3 and all(_is_int(v) for v in r)):
            return f"range {r!r} is not three integers [first, last, phase]"
        first, last, phase = r
        last = frames - 1 if last == -1 else last
        if phase not in (0, 1):
            return f"range {r!r}: phase must be 0 (approach) or 1 (transport)"
        if not 0 <= first <= last < frames:
            return f"range {r!r} is outside frames 0..{frames - 1}"
        if first <= previous_last:
            return f"range {r!r} overlaps or comes before the range ending at frame {previous_last}"
        previous_last = last
        out.append(first)
    return out


def apply_override(
    labels: EpisodeLabels,
    override_file: Path,
    frame_s: np.ndarray | None = None,
    first_frame: int = 0,
    recorded_frames: int | None = None,
) -> EpisodeLabels:
    """Replace the labels in the override's frame ranges (precedence over the automatic labels).

    Ranges must be integers, in increasing order and non-overlapping, and the result must stay monotonic
    (approach, then transport). ``frame_s`` (seconds of each frame) updates ``switch_time_s``. Ranges count the
    recorded file's frames; for a trimmed episode ``labels`` start at recorded frame ``first_frame`` of
    ``recorded_frames`` and the ranges are clipped to the kept span.
    """
    if not override_file.is_file():
        raise ValueError(f"{override_file}: not a file (an override is a JSON file)")
    try:
        data = json.loads(override_file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{override_file}: not valid JSON ({exc})") from None
    total = recorded_frames if recorded_frames is not None else labels.frames
    problem = _override_labels(data, total)
    if isinstance(problem, str):
        raise ValueError(f'{override_file}: bad override: {problem}; expected {{"ranges": [[first, last, phase]]}}')
    out = list(labels.labels)
    for first, last, phase in data["ranges"]:
        last = total - 1 if last == -1 else last
        lo, hi = max(first - first_frame, 0), min(last - first_frame, labels.frames - 1)
        if lo <= hi:
            out[lo : hi + 1] = [phase] * (hi - lo + 1)
    if any(a > b for a, b in zip(out, out[1:], strict=False)):
        back = next(i for i in range(1, len(out)) if out[i - 1] > out[i])
        raise ValueError(
            f"{override_file}: bad override: the labels go back from transport to approach at frame {back} "
            "(phases are monotonic: approach, then transport)"
        )
    switch = next((i for i, p in enumerate(out) if p == 1), None)
    labels.labels, labels.source, labels.low_confidence = out, "auto+override", False
    labels.switch_frame = switch
    if frame_s is not None:
        labels.switch_time_s = None if switch is None else round(float(frame_s[switch]), 4)
    return labels


def write_sidecar(path: Path, labels: EpisodeLabels) -> None:
    write_atomic(path, json.dumps(labels.to_json()))


def span_of(trim: tuple[float, float] | None) -> dict[str, float] | None:
    """What a sidecar records of the trim it was labelled under."""
    return None if trim is None else {"start_s": trim[0], "end_s": trim[1]}


def read_sidecar(
    episode_path: Path, frames: int | None = None, trim: tuple[float, float] | None = None
) -> dict[str, Any]:
    """The episode's labels sidecar, checked: a label (0 or 1) per frame (``frames`` when known), labelled under
    the episode's current ``trim`` (curation)."""
    path = sidecar_path(episode_path)
    if not path.is_file():
        if path.exists():
            raise ValueError(f"{path}: not a file (expected the episode's phase labels)")
        raise ValueError(f"{episode_path}: no phase labels (run magvla label-phases first)")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    labels = data.get("labels") if isinstance(data, dict) else None
    if not isinstance(labels, list) or not all(_is_int(v) and v in (0, 1) for v in labels):
        raise ValueError(f'{path}: damaged labels (needs "labels": a list of 0/1; run magvla label-phases again)')
    span = data.get("span")
    if (None if not isinstance(span, dict) else {k: span.get(k) for k in ("start_s", "end_s")}) != span_of(trim):
        now = f"trimmed to {trim[0]:g}-{trim[1]:g} s" if trim else "not trimmed"
        raise ValueError(
            f"{path}: labelled under another trim (the episode is now {now}); run magvla label-phases again"
        )
    if frames is not None and len(labels) != frames:
        raise ValueError(
            f"{path}: {len(labels)} labels for {frames} frames (stale or damaged; run magvla label-phases again)"
        )
    return data


def label_file(
    episode_path: Path,
    config: LabelerConfig | None = None,
    expected_frames: int | None = None,
    trim: tuple[float, float] | None = None,
) -> EpisodeLabels:
    """Label one raw episode file, apply its override if any, compare with ground truth, write the sidecar.

    ``expected_frames`` is the manifest's frame count of a finished episode: a file that fails its integrity
    check, or holds another count, raises DamagedEpisodeError and gets no labels. ``trim`` (the curation's kept
    span, s from the episode start) labels only the frames inside it; the sidecar records the span.
    """
    recorded = read_episode(episode_path)
    if not recorded.frames:
        raise RawEpisodeError(f"{episode_path}: holds no camera frames; nothing to label")
    problems = recorded.problems(expected_frames)
    if problems:
        raise DamagedEpisodeError(f"{episode_path}: damaged: {'; '.join(problems)}")
    episode, first_frame = trimmed(recorded, trim)
    if not episode.frames:
        raise RawEpisodeError(f"{episode_path}: no camera frames inside the kept span {trim}")
    try:
        labels = label_episode(episode, config)
    except ValueError as exc:  # a frame that passes the checks but does not decode
        raise DamagedEpisodeError(f"{episode_path}: damaged: {exc}") from None
    start = episode.meta["start_host_ns"]
    frame_s = (np.array([f.host_ns for f in episode.frames]) - start) / 1e9
    if override_path(episode_path).exists():
        labels = apply_override(labels, override_path(episode_path), frame_s, first_frame, len(recorded.frames))
    if trim is not None:
        labels.span = {"start_s": trim[0], "end_s": trim[1], "first_frame": first_frame}
    gt = ground_truth_phase(episode)
    if gt is not None:
        ours = np.array(labels.labels)
        gt_switch = np.flatnonzero(gt == 1)
        gt_time = float(frame_s[gt_switch[0]]) if len(gt_switch) else None
        error = None
        if gt_time is not None and labels.switch_time_s is not None:
            error = round(abs(labels.switch_time_s - gt_time), 4)
        labels.ground_truth = {
            "frame_accuracy": round(float(np.mean(ours == gt)), 5),
            "switch_time_s": gt_time,
            "switch_time_error_s": error,
        }
    write_sidecar(sidecar_path(episode_path), labels)
    return labels
