"""Resampling a raw episode onto the 10 Hz training timeline.

camera frames (30 Hz, real capture times) ──► 10 Hz grid from the first frame ──► nearest frame per grid
time within ``tolerance_s`` (a missing one is a gap) ──► state = both manipulators' (x, y) in ticks,
interpolated from their native-rate reports at the chosen frame's capture time ──► action = next state - state
(the last frame has no next state and is dropped) ──► phase = the label of the chosen frame

With ``history_frames`` (a trimmed episode's frames before its kept span, ``curation.with_history``), the grid is
continued backwards from the kept span's first frame over them, as far as each step finds a frame within the
tolerance: those rows (``Resampled.history_rows``, the first ones) hold the states and frames that came before the
kept span, for the history windows of its first samples; the kept rows are the same as without them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magvla_data.contract import ARMS, CAMERA_FPS
from magvla_data.errors import BadInput
from magvla_data.record.reader import RawEpisode


class EpisodeDataError(BadInput):
    """A raw episode that cannot become dataset episodes; the message names the episode and the cause."""


@dataclass
class Resampled:
    """One episode on the target timeline (K frames)."""

    frame_indices: np.ndarray  # (K,) into the raw episode's frames
    capture_time_s: np.ndarray  # (K,) real capture time from the episode start, s
    state_ticks: np.ndarray  # (K, 4) float32
    action_ticks: np.ndarray  # (K, 4) float32: next state - state
    phase: np.ndarray  # (K,) int64
    gaps: int  # grid times with no frame within the tolerance
    history_rows: int = 0  # the first rows come before the kept span: history only, never samples


def _states_at(episode: RawEpisode, t_ns: np.ndarray, key: str) -> np.ndarray:
    columns = []
    for arm in ARMS:
        reports = episode.topics.get(f"/manipulator/{arm}", [])
        if len(reports) < 2:
            raise EpisodeDataError(f"{key}: fewer than 2 position reports of the {arm} manipulator")
        t = np.array([r["host_ns"] for r in reports], dtype=np.int64)
        xy = np.array([r["position_ticks"][:2] for r in reports], dtype=float)
        if not np.isfinite(xy).all():
            raise EpisodeDataError(f"{key}: NaN or Inf in the {arm} manipulator's positions")
        if np.any(np.diff(t) <= 0):
            raise EpisodeDataError(f"{key}: {arm} manipulator timestamps are not strictly increasing")
        columns += [np.interp(t_ns, t, xy[:, 0]), np.interp(t_ns, t, xy[:, 1])]
    return np.stack(columns, axis=1)


def resample(
    episode: RawEpisode,
    labels: list[int],
    key: str,
    fps: float = 10.0,
    tolerance_s: float = 0.02,
    allow_gaps: bool = False,
    min_frames: int = 9,
    history_frames: int = 0,
) -> Resampled:
    """Put one raw episode on a ``fps`` grid; raises EpisodeDataError with the episode and the cause. ``labels``
    cover the frames after the first ``history_frames`` (the kept span)."""
    all_ns = np.array([f.host_ns for f in episode.frames], dtype=np.int64)
    frames_ns = all_ns[history_frames:]
    if len(frames_ns) < 2:
        raise EpisodeDataError(f"{key}: fewer than 2 camera frames")
    if len(labels) != len(frames_ns):
        raise EpisodeDataError(f"{key}: {len(labels)} phase labels for {len(frames_ns)} frames (relabel it)")
    steps = np.diff(all_ns)
    if np.any(steps == 0):
        raise EpisodeDataError(f"{key}: duplicate frame timestamps")
    if np.any(steps < 0):
        raise EpisodeDataError(f"{key}: frame timestamps are not monotonic")
    rate = 1e9 / float(np.median(steps))
    expected = float(episode.meta.get("camera_fps") or CAMERA_FPS)  # an imported LeRobot dataset's: its fps
    if abs(rate - expected) > 0.1 * expected:
        raise EpisodeDataError(f"{key}: camera runs at {rate:.1f} Hz, expected {expected:g} Hz")
    period_ns = round(1e9 / fps)
    grid = np.arange(frames_ns[0], frames_ns[-1] + 1, period_ns, dtype=np.int64)
    right = np.clip(np.searchsorted(frames_ns, grid), 1, len(frames_ns) - 1)
    left = right - 1
    nearest = np.where(grid - frames_ns[left] <= frames_ns[right] - grid, left, right)
    error_s = np.abs(frames_ns[nearest] - grid) / 1e9
    gaps = int(np.sum(error_s > tolerance_s))
    if gaps and not allow_gaps:
        worst = float(error_s.max())
        raise EpisodeDataError(
            f"{key}: {gaps} gap(s) in the video (nearest frame up to {worst:.3f} s away, "
            f"tolerance {tolerance_s} s); pass --allow-gaps to build anyway"
        )
    if len(grid) < min_frames + 1:
        raise EpisodeDataError(
            f"{key}: {len(grid)} frames at {fps:g} Hz; needs {min_frames + 1} for a 4-frame "
            "history plus a 5-step action chunk"
        )
    phases = np.asarray(labels, dtype=np.int64)[nearest]
    if not np.isin(phases, (0, 1)).all():
        raise EpisodeDataError(f"{key}: phase labels must be 0 or 1")
    before = _history_grid(all_ns[:history_frames], int(frames_ns[0]), period_ns, tolerance_s)
    nearest = np.concatenate([before, nearest + history_frames])
    phases = np.concatenate([np.full(len(before), phases[0]), phases])  # never a phase target: the span's first
    t_ns = all_ns[nearest]
    states = _states_at(episode, t_ns, key)
    start = int(episode.meta["start_host_ns"])
    return Resampled(
        frame_indices=nearest[:-1],
        capture_time_s=((t_ns - start) / 1e9)[:-1],
        state_ticks=states[:-1].astype(np.float32),
        action_ticks=np.diff(states, axis=0).astype(np.float32),
        phase=phases[:-1],
        gaps=gaps,
        history_rows=len(before),
    )


def _history_grid(history_ns: np.ndarray, first_ns: int, period_ns: int, tolerance_s: float) -> np.ndarray:
    """Indices into ``history_ns`` of the grid times first_ns - k * period (k = 1, 2, ...), oldest first, for as
    long as each finds a frame within the tolerance (a gap ends the history rather than being bridged)."""
    picked: list[int] = []
    for k in range(1, len(history_ns) + 1):
        t = first_ns - k * period_ns
        i = int(np.argmin(np.abs(history_ns - t)))
        if abs(int(history_ns[i]) - t) / 1e9 > tolerance_s:
            break
        picked.append(i)
    return np.array(picked[::-1], dtype=np.int64)
