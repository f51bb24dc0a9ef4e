"""The phase labeller: approach (0) / transport (1) for every frame of a raw episode, from the video and arm cues.

The switch comes when the cargo moves with the robot (see the package's docstring for the rule); the arm states
and the track's quality give the episode's confidence. ``label_file`` labels a recorded file: checked, trimmed to
the kept span, overridden where an override says so, compared with the simulator's ground truth, written as its
sidecar.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from magvla_data.contract import ARMS, CAMERA_FPS
from magvla_data.errors import BadInput, ConfigError
from magvla_data.labels.sidecar import EpisodeLabels, apply_override, override_path, sidecar_path, write_sidecar
from magvla_data.labels.tracking import SCALE, track_cargo
from magvla_data.record.curation import trimmed
from magvla_data.record.reader import DamagedEpisodeError, RawEpisode, RawEpisodeError, read_episode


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
        max_step_um: Largest plausible cargo motion in a frame period (1/30 s), um: a bigger jump means a lost
            track (after a gap in the frames, the motion over the gap per period).
        max_gap_s: A gap in the frames longer than this between the cargo's onset and the confirmed switch (a
            camera stall) leaves the switch time uncertain by as much: confidence 0, listed for review. So does a
            start that slow (the switch more than ``hold_s`` + this after the onset: the cargo stuck or crept),
            and the cargo still this long while the arms drive just after the switch (the motion labelled
            transport was not the robot's push: a drift, a bump, a cargo lost at once).
        push_check_s: The window after the switch in which the cargo must follow the driving arms, s.
        still_um_s: Cargo speed (over 0.2 s) under which it counts as still, um/s.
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
    max_gap_s: float = 0.5
    push_check_s: float = 2.0
    still_um_s: float = 30.0
    low_confidence: float = 0.6

    def __post_init__(self) -> None:
        if not self.um_per_px > 0:
            raise ConfigError(f"LabelerConfig.um_per_px must be > 0, got {self.um_per_px!r}")
        lo, hi = self.cargo_radius_um
        if not 0 < lo < hi:
            raise ConfigError("LabelerConfig.cargo_radius_um must be an increasing (min, max) pair > 0")
        if not 0 < self.onset_um < self.move_um:
            raise ConfigError("LabelerConfig.onset_um must be > 0 and below move_um")
        for f in ("hold_s", "sustain_s", "sustain_um", "arm_speed_ticks_s"):
            if getattr(self, f) < 0:
                raise ConfigError(f"LabelerConfig.{f} must be >= 0")
        if not 0 <= self.low_confidence <= 1 or not 0 <= self.min_track_score < self.good_track_score <= 1:
            raise ConfigError(
                "LabelerConfig needs 0 <= min_track_score < good_track_score <= 1, low_confidence in [0, 1]"
            )
        if not self.max_step_um > 0 or not self.max_gap_s > 0 or not self.push_check_s > 0 or not self.still_um_s > 0:
            raise ConfigError("LabelerConfig.max_step_um, max_gap_s, push_check_s and still_um_s must be > 0")


# -- arm cue ----------------------------------------------------------------------------------------------------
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


def d_um_xy(positions: np.ndarray, um_per_px: float) -> np.ndarray:
    """The tracked cargo positions (N, 2) in um."""
    return positions * SCALE * um_per_px


STILL_WINDOW_S = 0.2  # the cargo's speed is taken over this much time


def _still_while_driving_s(
    frame_s: np.ndarray, cargo_um: np.ndarray, arms: np.ndarray, switch: int, cfg: LabelerConfig
) -> float:
    """The longest time (s) in the ``push_check_s`` after the switch that the cargo stayed still while an arm
    drove: the robot was not pushing it."""
    lag = np.searchsorted(frame_s, frame_s - STILL_WINDOW_S)  # the frame ~0.2 s before each
    speed = np.linalg.norm(cargo_um - cargo_um[lag], axis=1) / np.maximum(frame_s - frame_s[lag], 1e-6)
    window = np.flatnonzero((frame_s >= frame_s[switch]) & (frame_s <= frame_s[switch] + cfg.push_check_s))
    longest, since = 0.0, None
    for j in window:
        if lag[j] < j and speed[j] < cfg.still_um_s and arms[j] > cfg.arm_speed_ticks_s:
            since = frame_s[j] if since is None else since
            longest = max(longest, float(frame_s[j] - since))
        else:
            since = None
    return longest


def label_episode(episode: RawEpisode, config: LabelerConfig | None = None) -> EpisodeLabels:
    """Automatic labels of one episode (overrides not applied)."""
    cfg = config or LabelerConfig()
    n = len(episode.frames)
    if n == 0:
        raise BadInput(f"{episode.path}: the episode has no camera frames")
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
        d_um = np.linalg.norm(positions - positions[0], axis=1) * SCALE * um_per_px
        decided = n  # frames the decision rests on: all of them, unless a switch is confirmed earlier
        onset = 0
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
        periods = np.maximum(np.diff(frame_s[:decided]) * CAMERA_FPS, 1.0)  # frame periods apart (> 1: a gap)
        steps = np.linalg.norm(np.diff(positions[:decided], axis=0), axis=1) / periods
        max_step = float(steps.max(initial=0.0)) * SCALE * um_per_px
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
            # a gap in the frames between the cargo's onset and the confirmed switch (a camera stall): the switch
            # may lie anywhere in it, and the track had to find the cargo again after it
            gap_s = float(np.diff(frame_s[onset:decided]).max(initial=0.0))
            cues["max_gap_at_switch_s"] = round(gap_s, 3)
            gap_term = 0.0 if gap_s > cfg.max_gap_s else 1.0
            # the switch lies between the cargo's onset and the motion that confirmed it: a slow start (a cargo
            # that stuck under the robot, or crept) leaves it anywhere in between
            slow_start_s = float(frame_s[switch] - frame_s[onset]) - cfg.hold_s
            cues["slow_start_s"] = round(max(slow_start_s, 0.0), 3)
            still_s = _still_while_driving_s(frame_s, d_um_xy(positions, um_per_px), arms, switch, cfg)
            cues["still_after_switch_s"] = round(still_s, 3)
            push_term = 0.0 if max(slow_start_s, still_s) > cfg.max_gap_s else 1.0
            confidence = min(track_term, driving, gap_term, push_term)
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


def label_file(
    episode_path: Path,
    config: LabelerConfig | None = None,
    expected_frames: int | None = None,
    trim: tuple[float, float] | None = None,
    override_file: Path | None = None,
) -> EpisodeLabels:
    """Label one raw episode file, apply its override if any, compare with ground truth, write the sidecar.

    ``override_file`` is the override to apply (default: the episode's own, ``override_path``, where it exists).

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
    override_file = override_file or override_path(episode_path)
    if override_file.exists():
        labels = apply_override(labels, override_file, frame_s, first_frame, len(recorded.frames))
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
