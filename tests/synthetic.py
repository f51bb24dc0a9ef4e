"""Synthetic raw sessions with chosen timelines (drops, duplicates, NaNs, wrong rates) for dataset tests."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from magvla_data.labels import EpisodeLabels, sidecar_path, write_sidecar
from magvla_data.record.session import Session
from magvla_data.record.writer import EPISODE_META_KEYS, EpisodeWriter
from magvla_data.rig.interfaces import CameraFrame

# a build whose videos only need to exist (the test is not about the codec): x264's fastest preset instead of the
# default libsvtav1, a fraction of the encoding time, the same dataset otherwise (docs/dataset.md, "Video codec")
FAST_VIDEO = {"vcodec": "h264", "preset": "ultrafast"}
FAST_VIDEO_ARGS = ("--vcodec", "h264", "--preset", "ultrafast")

_JPEG = cv2.imencode(".jpg", np.full((960, 1280, 3), 128, np.uint8))[1].tobytes()


def _jpeg(index: int, shape: tuple[int, int] = (960, 1280)) -> bytes:
    """A grey frame, marked with the episode index so that episodes differ (build-dataset refuses copies)."""
    if index == 0 and shape == (960, 1280):
        return _JPEG
    image = np.full((*shape, 3), 128, np.uint8)
    image[:8, : 8 * index] = 0
    return cv2.imencode(".jpg", image)[1].tobytes()


def write_episode(
    session: Session,
    task: str,
    frame_s: np.ndarray,
    state_fn=None,
    labels: list[int] | None = None,
    report_hz: float = 40.0,
    with_labels: bool = True,
    frame_shape: tuple[int, int] = (960, 1280),
    extra_messages: list[tuple[str, object]] = (),  # type: ignore[assignment]
    end_changes: dict[str, object] | None = None,
) -> Path:
    """One raw episode with frames at ``frame_s`` (seconds), (H, W) ``frame_shape``, and manipulator reports at
    ``report_hz``; ``extra_messages`` (topic, payload) are written as they are before the end record, whose values
    ``end_changes`` replaces (a test's malformed content in a file whose CRCs are fine)."""
    entry = session.begin(task, 0, 0)
    meta = {k: None for k in EPISODE_META_KEYS} | {
        "format_version": 1,
        "episode_index": entry.index,
        "task": task,
        "software_version": "test",
        "start_host_ns": 0,
        "um_per_tick": 1.0,
    }
    w = EpisodeWriter(session.path_of(entry), meta)
    end_s = float(frame_s[-1]) + 0.2
    state_fn = state_fn or (lambda t: np.array([1000 + 100 * t, 2000.0, 3000 - 50 * t, 4000 + 10 * t]))
    # reports first (in time order), then the frames in the order given (a test may want them out of order)
    events: list[tuple[int, int, object]] = [
        (round(t * 1e9), 1, j) for j, t in enumerate(np.arange(0.0, end_s, 1 / report_hz))
    ]
    events += [(round(t * 1e9), 0, i) for i, t in enumerate(frame_s)]
    jpeg = _jpeg(entry.index, frame_shape)
    for t_ns, kind, i in events:
        if kind == 0:
            w.write_frame(CameraFrame(host_ns=t_ns, seq=int(i) + 1, image=np.zeros((1, 1, 3), np.uint8)), jpeg)
        else:
            s = state_fn(t_ns / 1e9)
            for arm, xy in (("left", s[:2]), ("right", s[2:])):
                w.write_json(
                    f"/manipulator/{arm}",
                    {
                        "host_ns": t_ns,
                        "seq": int(i) + 1,
                        "device_time_s": None,
                        "position_ticks": [float(xy[0]), float(xy[1]), 0.0],
                        "busy": True,
                    },
                    seq=int(i) + 1,
                )
    for topic, payload in extra_messages:
        t_ns = round(end_s * 1e9) - 1
        w._add(topic, t_ns, t_ns, 0, json.dumps(payload).encode())
    w.close(
        {
            "status": "complete",
            "reason": None,
            "end_host_ns": round(end_s * 1e9),
            "frames": len(frame_s),
            "dropped_frames": 0,
            "camera_stalls": 0,
            "stalls": 0,
            "summary": None,
        }
        | (end_changes or {})
    )
    session.finish(entry, "complete", None, frames=len(frame_s), duration_s=end_s)
    path = session.path_of(entry)
    if with_labels:
        n = len(frame_s)
        labels = labels if labels is not None else [0] * (n // 2) + [1] * (n - n // 2)
        write_sidecar(sidecar_path(path), EpisodeLabels(path.name, task, n, labels, None, None, 1.0, False, "auto"))
    return path


def regular(seconds: float, fps: float = 30.0) -> np.ndarray:
    return np.arange(0.0, seconds, 1.0 / fps)


def synthetic_session(root: Path, tasks: str = "ABCA", seconds: float = 3.0) -> Path:
    """A session of one synthetic episode per letter of ``tasks``, each ``seconds`` long at 30 Hz, labelled."""
    session = Session.open(root)
    for task in tasks:
        write_episode(session, task, regular(seconds))
    return root


def record_labelled_session(root: Path, max_duration_s: float, tasks: str = "ABCA", first_seed: int = 10) -> Path:
    """A simulated session of one episode per task (seeds from ``first_seed``), recorded and labelled."""
    from magvla_data.labels import label_file
    from magvla_data.record.sim_recorder import SimRecordConfig, record_sim_session

    for k, task in enumerate(tasks):
        config = SimRecordConfig(task=task, episodes=1, seed=first_seed + k, max_duration_s=max_duration_s)
        record_sim_session(root, replace(config, jpeg_quality=60))
    session = Session.open(root)
    for entry in session.episodes:
        label_file(session.path_of(entry))
    return root


def train_argv(ds: Path, run: Path, preset: str, *options: str) -> list[str]:
    """``magvla train DS --out RUN --preset PRESET OPTIONS...`` as CLI arguments."""
    return ["train", str(ds), "--out", str(run), "--preset", preset, *options]
