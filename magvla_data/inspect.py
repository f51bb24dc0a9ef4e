"""``magvla inspect``: a raw or a dataset episode in Rerun, laid out for a first look.

Entities (both kinds of episode):

    microscope                  the video, compressed: the raw JPEG frames (raw episodes) or the episode's span of
                                the dataset's MP4, cut without re-encoding (AssetVideo + one VideoFrameReference
                                per frame, dataset episodes)
    arms/{left,right}/{x,y}     manipulator positions over time, ticks
    trajectory/{left,right}     both arms' 2-D paths, ticks
    phase/label                 the phase labels (0 approach, 1 transport); phase/ground_truth in simulated sessions
    prompt                      the episode's prompt (dataset) or task (raw)
    haptic/{left,right}/{x,z}   stylus positions, mm (raw)
    action/{dx,dy}_{left,right} the recorded actions, ticks per step (dataset)

The timeline ``time`` is seconds since the episode start (real capture times).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from magvla_data.atomic import OutputLock, temp_name
from magvla_data.contract import ACTION_KEY, ARMS, HISTORY_ONLY_KEY, SPLIT_FILE, STATE_KEY
from magvla_data.dataset.videos import video_file, video_span_s
from magvla_data.errors import BadInput, as_environment_error
from magvla_data.labels import ground_truth_phase, read_sidecar, sidecar_path
from magvla_data.record.reader import read_episode
from magvla_data.record.session import Session


class InspectError(BadInput):
    """A path or episode that cannot be shown; the message names it and the cause."""


def _blueprint(with_haptic: bool) -> Any:
    import rerun.blueprint as rrb

    plots = [
        rrb.TimeSeriesView(origin="arms", name="arm positions (ticks)"),
        rrb.TimeSeriesView(origin="phase", name="phase"),
    ]
    plots.append(
        rrb.TimeSeriesView(
            origin="haptic" if with_haptic else "action",
            name="haptic input (mm)" if with_haptic else "actions (ticks/step)",
        )
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="microscope", name="microscope"),
                rrb.TextDocumentView(origin="prompt", name="prompt"),
                row_shares=[5, 1],
            ),
            rrb.Vertical(*plots, rrb.Spatial2DView(origin="trajectory", name="arm trajectories (ticks)")),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _series(rr: Any, path: str, t_s: np.ndarray, values: np.ndarray) -> None:
    rr.send_columns(path, indexes=[rr.TimeColumn("time", duration=t_s)], columns=rr.Scalars.columns(scalars=values))


def _log_arms(rr: Any, t_s: np.ndarray, xy: dict[str, np.ndarray]) -> None:
    colors = {"left": (40, 120, 230), "right": (230, 90, 40)}
    for arm, pos in xy.items():
        _series(rr, f"arms/{arm}/x", t_s[arm] if isinstance(t_s, dict) else t_s, pos[:, 0])
        _series(rr, f"arms/{arm}/y", t_s[arm] if isinstance(t_s, dict) else t_s, pos[:, 1])
        rr.log(f"trajectory/{arm}", rr.LineStrips2D([pos[:, :2]], colors=[colors[arm]]), static=True)


def log_raw_episode(rr: Any, path: Path) -> list[str]:
    """Log a raw episode; returns what is wrong with the file (shown anyway: damage is what one wants to see)."""
    episode = read_episode(path)
    problems = episode.problems()
    start = int(episode.meta["start_host_ns"])
    frame_s = (np.array([f.host_ns for f in episode.frames]) - start) / 1e9
    for t, frame in zip(frame_s, episode.frames, strict=True):
        rr.set_time("time", duration=float(t))
        rr.log("microscope", rr.EncodedImage(contents=frame.jpeg, media_type="image/jpeg"))
    times, xy = {}, {}
    for arm in ARMS:
        reports = episode.topics.get(f"/manipulator/{arm}", [])
        if reports:
            times[arm] = (np.array([r["host_ns"] for r in reports]) - start) / 1e9
            xy[arm] = np.array([r["position_ticks"][:2] for r in reports], dtype=float)
        samples = episode.topics.get(f"/haptic/{arm}", [])
        if samples:
            ht = (np.array([s["host_ns"] for s in samples]) - start) / 1e9
            hp = np.array([s["position_mm"] for s in samples], dtype=float)
            _series(rr, f"haptic/{arm}/x", ht, hp[:, 0])
            _series(rr, f"haptic/{arm}/z", ht, hp[:, 2])
    _log_arms(rr, times, xy)  # type: ignore[arg-type]
    if sidecar_path(path).exists():
        try:
            trim = _curation_trim(path, episode.meta)
            data = read_sidecar(path, frames=None if trim else len(episode.frames), trim=trim)
            labels = np.array(data["labels"], dtype=float)
            first = int((data.get("span") or {}).get("first_frame", 0))  # a trimmed episode's labels: its kept span
            if first + len(labels) > len(frame_s):
                raise BadInput(f"{path}: {len(labels)} labels from frame {first} for {len(frame_s)} frames")
            _series(rr, "phase/label", frame_s[first : first + len(labels)], labels)
        except ValueError as exc:
            problems.append(f"labels not shown: {str(exc).split(': ', 1)[-1]}")
    gt = ground_truth_phase(episode)
    if gt is not None:
        _series(rr, "phase/ground_truth", frame_s, gt.astype(float))
    meta = episode.meta
    text = f"task {meta.get('task')} · operator {meta.get('operator')} · seed {meta.get('seed')} · {episode.status}"
    rr.log("prompt", rr.TextDocument(text), static=True)
    return problems


def _curation_trim(path: Path, meta: dict[str, Any]) -> tuple[float, float] | None:
    """The curator's trim of the episode at ``path`` (its session's curation.json), or None."""
    from magvla_data.record.curation import Curation, CurationError

    index = meta.get("episode_index")
    if not isinstance(index, int):
        return None
    try:
        return Curation.load(path.parent).state(index).trim
    except CurationError:
        return None


def log_dataset_episode(rr: Any, root: Path, episode_index: int) -> None:
    import pandas as pd

    info = json.loads((root / "meta" / "info.json").read_text())
    episodes = pd.concat(pd.read_parquet(p) for p in sorted((root / "meta" / "episodes").rglob("*.parquet")))
    row = episodes[episodes["episode_index"] == episode_index]
    if row.empty:
        raise InspectError(f"{root}: no episode {episode_index} (it has {len(episodes)})")
    row = row.iloc[0]
    data = pd.concat(pd.read_parquet(p) for p in sorted((root / "data").rglob("*.parquet")))
    ep = data[data["episode_index"] == episode_index].sort_values("frame_index")
    video = video_file(root, info, row)
    from_s, to_s = video_span_s(row)
    blob, shift_s = episode_video(video, from_s, to_s)
    rr.log("microscope", rr.AssetVideo(contents=blob, media_type="video/mp4"), static=True)
    t_s = np.stack(ep["capture_time_s"].to_numpy()).ravel().astype(float)
    stamps = ep["timestamp"].to_numpy().astype(float) + from_s - shift_s
    rr.send_columns(
        "microscope",
        indexes=[rr.TimeColumn("time", duration=t_s)],
        columns=rr.VideoFrameReference.columns_nanos(np.round(stamps * 1e9).astype(np.int64)),
    )
    state = np.stack(ep[STATE_KEY].to_numpy()).astype(float)
    action = np.stack(ep[ACTION_KEY].to_numpy()).astype(float)
    _log_arms(rr, t_s, {"left": state[:, 0:2], "right": state[:, 2:4]})
    for i, name in enumerate(info["features"][ACTION_KEY]["names"]):
        _series(rr, f"action/{name}", t_s, action[:, i])
    _series(rr, "phase/label", t_s, np.stack(ep["phase"].to_numpy()).ravel().astype(float))
    if HISTORY_ONLY_KEY in ep and (np.stack(ep[HISTORY_ONLY_KEY].to_numpy()) == 1).any():  # before a trim
        _series(rr, "phase/history_only", t_s, np.stack(ep[HISTORY_ONLY_KEY].to_numpy()).ravel().astype(float))
    tasks = pd.read_parquet(root / "meta" / "tasks.parquet")
    task_index = int(ep["task_index"].iloc[0])
    prompt = next((str(name) for name, r in tasks.iterrows() if int(r["task_index"]) == task_index), "?")
    rr.log("prompt", rr.TextDocument(prompt), static=True)


def episode_video(video: Path, from_s: float, to_s: float) -> tuple[bytes, float]:
    """The span [from_s, to_s) of a split's MP4 (which holds every episode of the split) as its own MP4.

    Packets are copied, not re-encoded, from the last keyframe at or before ``from_s``; returns the MP4's bytes
    and the shift (s) to subtract from a time in ``video`` to get the time in the returned clip.
    """
    import io

    import av

    with av.open(str(video)) as src:
        stream = src.streams.video[0]
        tb = float(stream.time_base or 1)
        timed = sorted(((int(p.pts), p) for p in src.demux(stream) if p.pts is not None), key=lambda x: x[0])
        start = 0
        for i, (pts, p) in enumerate(timed):
            if pts * tb > from_s + 1e-6:
                break
            if p.is_keyframe:
                start = i
        chosen = [(pts, p) for pts, p in timed[start:] if pts * tb < to_s - 1e-6]
        if not chosen:
            raise InspectError(f"{video}: holds no frames between {from_s:.2f} and {to_s:.2f} s")
        shift = min(int(p.dts) if p.dts is not None else pts for pts, p in chosen)
        buf = io.BytesIO()
        with av.open(buf, "w", format="mp4") as out:
            copy = out.add_stream_from_template(stream, opaque=True)
            for pts, p in chosen:
                p.pts = pts - shift
                if p.dts is not None:
                    p.dts = int(p.dts) - shift
                p.stream = copy
                out.mux(p)
    return buf.getvalue(), shift * tb


def resolve(path: Path, episode: int) -> tuple[str, Path]:
    """('raw', episode file) or ('dataset', split root) for what ``path`` points to."""
    path = Path(path)
    if path.is_file() and path.suffix == ".mcap":
        return "raw", path
    if (path / "session.json").is_file():
        session = Session.open(path, create=False)
        matches = [e for e in session.episodes if e.index == episode]
        if not matches:
            raise InspectError(f"{path}: no episode {episode} (episodes: {[e.index for e in session.episodes]})")
        entry = matches[0]
        if entry.status == "recording" and session.live_owner:
            raise InspectError(f"{path}: episode {episode} is being recorded by {session.live_owner}; inspect it later")
        if not session.path_of(entry).exists():
            raise InspectError(
                f"{session.path_of(entry)}: missing (the manifest lists episode {episode} as {entry.status})"
            )
        return "raw", session.path_of(entry)
    if (path / "meta" / "info.json").is_file():
        return "dataset", path
    if (path / SPLIT_FILE).is_file():
        raise InspectError(f"{path}: a dataset folder; point at one split, e.g. {path / 'test'}")
    raise InspectError(f"{path}: not a raw session, an episode file or a LeRobot dataset")


def inspect(
    path: Path, episode: int, save: Path | None = None, spawn: bool = False, serve: bool = False
) -> tuple[str, list[str]]:
    """Log one episode to Rerun (saved to ``save``, a spawned viewer, or a served web viewer).

    Returns its kind and what is wrong with it (damage of a raw file). ``save`` appears only when complete.
    """
    import rerun as rr

    kind, target = resolve(path, episode)
    if spawn and not shutil.which("rerun") and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        raise InspectError("--spawn needs a display and the Rerun viewer; use --save FILE.rrd or --serve here")
    with OutputLock(save, "magvla inspect") if save is not None else contextlib.nullcontext():
        return _log(rr, kind, target, episode, save, spawn, serve)


def _log(
    rr: Any, kind: str, target: Path, episode: int, save: Path | None, spawn: bool, serve: bool
) -> tuple[str, list[str]]:
    rec = rr.RecordingStream("magvla-inspect")
    tmp = temp_name(save, f"{os.getpid()}.rrd") if save is not None else None
    problems: list[str] = []
    try:
        with rec:
            if tmp is not None:
                rec.save(str(tmp))
            elif spawn:
                rec.spawn()
            elif serve:
                uri = rec.serve_grpc()
                rr.serve_web_viewer(connect_to=uri)
            if kind == "raw":
                problems = log_raw_episode(rr, target)
            else:
                log_dataset_episode(rr, target, episode)
            rec.send_blueprint(_blueprint(with_haptic=kind == "raw"))
            rec.flush()
        if tmp is not None and save is not None:
            rec.disconnect()  # completes the .rrd file (footer)
            os.replace(tmp, save)
    except BaseException as exc:
        if tmp is not None:
            with contextlib.suppress(Exception):
                rec.disconnect()
            with contextlib.suppress(OSError):
                tmp.unlink()
        refused = as_environment_error(exc, save) if save is not None else None
        if refused is not None:
            raise refused from exc
        raise
    return kind, problems
