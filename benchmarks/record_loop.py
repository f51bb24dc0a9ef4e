"""Recording in real time: magvla's recorder vs LeRobot's streaming writer on the same frames.

    python benchmarks/record_loop.py [--duration 300] [--lerobot-codec libsvtav1] [--json]

magvla: the simulated rig at 1280x960, 30 Hz, paced to the wall clock (``--realtime``), one episode of
``--duration`` seconds (the scripted operator finishes its task and then holds), written to MCAP by the threaded
sink. Reported: dropped frames, frame-interval jitter p50/p99 (|interval - 1/30 s|, host receive times),
control-loop rate, writer lag (hand-over to written) p50/p99.

LeRobot: the same deterministic episode rendered again at the same pace and handed frame by frame to
``LeRobotDataset.add_frame`` with ``streaming_encoding=True`` (its real-time path), then ``save_episode`` and
``finalize``. Reported: frames that reached the video, the capture-loop jitter with ``add_frame`` in the loop,
the time ``add_frame`` blocks the loop p50/p99, and how long saving takes after the last frame.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from magvla_data.record.reader import read_episode
from magvla_data.record.sim_recorder import SimRecordConfig, record_sim_session
from magvla_data.sim.episode import EpisodeRunner
from magvla_data.sim.rig import SimRigConfig

PERIOD_S = 1.0 / 30.0


def _jitter_ms(t_ns: np.ndarray) -> dict[str, float]:
    dev = np.abs(np.diff(t_ns) / 1e9 - PERIOD_S) * 1e3
    return {
        "p50": round(float(np.percentile(dev, 50)), 3),
        "p99": round(float(np.percentile(dev, 99)), 3),
        "max": round(float(dev.max()), 3),
    }


def bench_magvla(duration_s: float, workdir: Path) -> dict[str, object]:
    out = workdir / "raw"
    cfg = SimRecordConfig(task="B", episodes=1, seed=0, realtime=True, max_duration_s=duration_s, hold_s=1e9)
    start = time.monotonic()
    (result,) = record_sim_session(out, cfg)
    wall = time.monotonic() - start
    episode = read_episode(out / "episode_000000.mcap", with_frames=False)
    frames_t = np.array([f.host_ns for f in episode.frames])
    seqs = np.array([f.seq for f in episode.frames])
    commands = np.array([m["host_ns"] for m in episode.topics["/command/left"]])
    end = episode.end or {}
    return {
        "frames_written": len(frames_t),
        "frames_expected": round(duration_s * 30),
        "dropped_frames": int(end.get("dropped_frames", -1)) + int((np.diff(seqs) - 1).sum()),
        "frame_interval_jitter_ms": _jitter_ms(frames_t),
        "control_loop_hz": round(float((len(commands) - 1) / ((commands[-1] - commands[0]) / 1e9)), 1),
        "writer_lag_ms": {k: round(v, 2) for k, v in result.frame_lag_ms.items()},
        "control_ticks_dropped": result.dropped_ticks,
        "file_mb": round((out / "episode_000000.mcap").stat().st_size / 1e6, 1),
        "wall_s": round(wall, 1),
    }


def bench_lerobot(duration_s: float, workdir: Path, codec: str) -> dict[str, object]:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.images.microscope": {
            "dtype": "video",
            "shape": [960, 1280, 3],
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": [4], "names": ["x_left", "y_left", "x_right", "y_right"]},
    }
    ds = LeRobotDataset.create(
        "magvla/bench",
        fps=30,
        features=features,
        root=workdir / "lerobot",
        use_videos=True,
        streaming_encoding=True,
        rgb_encoder=RGBEncoderConfig(vcodec=codec),
        video_backend="pyav",
    )
    runner = EpisodeRunner(SimRigConfig(task="B", seed=0), max_duration_s=duration_s, hold_s=1e9)
    rig = runner.rig
    t0 = time.monotonic_ns()
    capture_t, add_ms = [], []
    while not runner.done:
        target = t0 + rig.clock.now_ns
        lag = target - time.monotonic_ns()
        if lag > 200_000:
            time.sleep((lag - 100_000) / 1e9)
        while time.monotonic_ns() < target:
            pass
        runner.advance()
        if rig.frame_due:
            frame = rig.camera.read()
            capture_t.append(time.monotonic_ns())
            state = np.concatenate([m.position_ticks[:2] for m in rig.manipulators]).astype(np.float32)
            a = time.perf_counter()
            ds.add_frame({"observation.images.microscope": frame.image, "observation.state": state, "task": "bench"})
            add_ms.append((time.perf_counter() - a) * 1e3)
    last = time.monotonic()
    ds.save_episode()
    ds.finalize()
    save_s = time.monotonic() - last
    videos = list((workdir / "lerobot" / "videos").rglob("*.mp4"))
    import av

    with av.open(str(videos[0])) as container:
        frames_in_video = sum(1 for _ in container.decode(video=0))
    return {
        "codec": codec,
        "frames_added": len(capture_t),
        "frames_in_video": frames_in_video,
        "dropped_frames": len(capture_t) - frames_in_video,
        "frame_interval_jitter_ms": _jitter_ms(np.array(capture_t)),
        "add_frame_blocking_ms": {
            "p50": round(float(np.percentile(add_ms, 50)), 2),
            "p99": round(float(np.percentile(add_ms, 99)), 2),
        },
        "save_after_last_frame_s": round(save_s, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=300.0, help="episode length in seconds (default 300)")
    parser.add_argument("--lerobot-codec", default="libsvtav1", help="LeRobot encoder (its default: libsvtav1)")
    parser.add_argument("--skip-lerobot", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    workdir = Path(tempfile.mkdtemp(prefix="magvla-bench-"))
    try:
        result: dict[str, object] = {
            "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "duration_s": args.duration,
            "magvla": bench_magvla(args.duration, workdir),
        }
        if not args.skip_lerobot:
            result["lerobot_streaming"] = bench_lerobot(args.duration, workdir, args.lerobot_codec)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    print(json.dumps(result, indent=None if args.json else 2))


if __name__ == "__main__":
    main()
