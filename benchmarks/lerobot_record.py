"""``magvla record`` against ``lerobot-record`` (through magvla's plugins) on the same simulated rig and machine.

    python benchmarks/lerobot_record.py --duration 20 --kill-at 8 [--streaming] [--json]

Both record task B at 1280x960, 30 Hz, paced to the wall clock. Measured:
- frames kept against the frames a 30 Hz camera gives in that time (dropped frames);
- frame-interval jitter |interval - 33.3 ms| p50 / p99 / max, from each frame's capture time (magvla: the host
  receive time in the MCAP file; LeRobot: the magvla_sim robot's observation times, MAGVLA_OBSERVATION_TRACE,
  since LeRobot's own timestamps are frame_index / fps and cannot show jitter);
- what a ``kill -9`` at ``--kill-at`` s into the episode costs: the seconds of that episode still readable
  afterwards (magvla: after ``magvla recover``; LeRobot: what ``LeRobotDataset`` loads).

``--streaming``: ``lerobot-record`` with ``--dataset.streaming_encoding=true`` (video encoded while recording, as
docs/lerobot.md runs it) instead of its default (a PNG per frame, encoded when the episode ends).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PERIOD_MS = 1000 / 30


def _jitter(times_ns: np.ndarray) -> dict[str, float]:
    if len(times_ns) < 3:
        return {"p50_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan")}
    dev = np.abs(np.diff(times_ns) / 1e6 - PERIOD_MS)
    return {
        "p50_ms": round(float(np.percentile(dev, 50)), 3),
        "p99_ms": round(float(np.percentile(dev, 99)), 3),
        "max_ms": round(float(dev.max()), 3),
    }


def _magvla_cmd(out: Path, duration: float) -> list[str]:
    return [str(BIN / "magvla"), "record", "--backend", "sim", "--task", "B", "--seed", "3", "--realtime"] + [
        "--max-duration",
        str(duration),
        "--out",
        str(out),
    ]


def _lerobot_cmd(root: Path, duration: float, streaming: bool = False) -> list[str]:
    return [
        str(BIN / "lerobot-record"),
        "--robot.type=magvla_sim",
        "--robot.task=B",
        "--robot.seed=3",
        "--teleop.type=magvla_scripted",
        "--dataset.repo_id=local/bench",
        f"--dataset.root={root}",
        "--dataset.num_episodes=1",
        "--dataset.single_task=push the cargo through the channel",
        f"--dataset.episode_time_s={duration}",
        "--dataset.reset_time_s=0",
        "--dataset.push_to_hub=false",
        "--display_data=false",
        "--play_sounds=false",
        *(["--dataset.streaming_encoding=true"] if streaming else []),
    ]


def _env(work: Path, trace: Path | None = None) -> dict[str, str]:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(work / "home")}
    env["HF_LEROBOT_CALIBRATION"] = str(work / "calibration")
    if trace is not None:
        env["MAGVLA_OBSERVATION_TRACE"] = str(trace)
    return env


def magvla_run(work: Path, duration: float) -> dict[str, object]:
    from magvla_data.record.reader import read_episode

    out = work / "RAW"
    subprocess.run(_magvla_cmd(out, duration), check=True, capture_output=True, env=_env(work))
    ep = read_episode(out / "episode_000000.mcap", with_frames=False)
    t = np.array([f.host_ns for f in ep.frames])
    span_s = (t[-1] - t[0]) / 1e9
    return {
        "frames": len(t),
        "expected": int(round(span_s * 30)) + 1,
        "dropped": (ep.end or {}).get("dropped_frames"),
        "jitter": _jitter(t),
    }


def lerobot_run(work: Path, duration: float, streaming: bool = False) -> dict[str, object]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, trace = work / "LR", work / "trace.txt"
    cmd = _lerobot_cmd(root, duration, streaming)
    subprocess.run(cmd, check=True, capture_output=True, env=_env(work, trace))
    ds = LeRobotDataset("local/bench", root=root, video_backend="pyav")
    t = np.array([int(line.split()[0]) for line in trace.read_text().splitlines()])
    return {"frames": int(ds.meta.total_frames), "expected": int(round(duration * 30)), "jitter": _jitter(t)}


def _kill_into_the_episode(cmd: list[str], env: dict[str, str], started: Callable[[], bool], seconds: float) -> None:
    """Run ``cmd`` and kill -9 it ``seconds`` after ``started()`` first holds (its episode began), whatever its
    start-up took on this machine."""
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while not started() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(seconds)
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def magvla_kill(work: Path, duration: float, kill_at: float) -> dict[str, object]:
    from magvla_data.record.session import Session

    out = work / "RAW_kill"
    episode = out / "episode_000000.mcap"  # made as the episode starts
    _kill_into_the_episode(_magvla_cmd(out, duration), _env(work), episode.is_file, kill_at)
    subprocess.run([str(BIN / "magvla"), "recover", str(out)], check=True, capture_output=True)
    entry = Session.open(out).episodes[0]
    return {"status": entry.status, "kept_s": round(entry.duration_s, 2), "frames": entry.frames}


def lerobot_kill(work: Path, duration: float, kill_at: float, streaming: bool = False) -> dict[str, object]:
    root, trace = work / "LR_kill", work / "trace_kill.txt"
    cmd = _lerobot_cmd(root, duration, streaming)
    _kill_into_the_episode(cmd, _env(work, trace), lambda: trace.is_file() and trace.stat().st_size > 0, kill_at)
    observed_s = 0.0
    if trace.is_file():
        t = np.array([int(line.split()[0]) for line in trace.read_text().splitlines()])
        observed_s = (t[-1] - t[0]) / 1e9 if len(t) > 1 else 0.0
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        ds = LeRobotDataset("local/bench", root=root, video_backend="pyav")
        kept = int(ds.meta.total_frames) / 30
    except Exception as exc:  # noqa: BLE001 - whatever LeRobot says about a killed recording
        kept, note = 0.0, f"{type(exc).__name__}: {str(exc).splitlines()[0][:120]}"
    else:
        note = ""
    return {"recorded_before_kill_s": round(observed_s, 2), "kept_s": round(kept, 2), "load": note or "ok"}


def main() -> None:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # LeRobotDataset on a killed recording: never ask the hub
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--kill-at", type=float, default=8.0)
    parser.add_argument("--streaming", action="store_true", help="lerobot-record with --dataset.streaming_encoding")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="magvla-bench-"))
    try:
        result = {
            "duration_s": args.duration,
            "lerobot_streaming_encoding": args.streaming,
            "magvla": magvla_run(work, args.duration),
            "lerobot": lerobot_run(work, args.duration, args.streaming),
            "kill_at_s": args.kill_at,
            "magvla_kill": magvla_kill(work, args.duration, args.kill_at),
            "lerobot_kill": lerobot_kill(work, args.duration, args.kill_at, args.streaming),
        }
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if args.json:
        print(json.dumps(result))
        return
    m, lr = result["magvla"], result["lerobot"]
    print(f"{'':28} {'magvla record':>22} {'lerobot-record':>22}")
    print(
        f"{'frames kept / expected':28} {m['frames']:>10} / {m['expected']:<9} {lr['frames']:>10} / {lr['expected']:<9}"
    )
    for k in ("p50_ms", "p99_ms", "max_ms"):
        print(f"{'jitter ' + k:28} {m['jitter'][k]:>22} {lr['jitter'][k]:>22}")
    print(f"kill -9 at {args.kill_at:g} s: magvla {result['magvla_kill']}; lerobot {result['lerobot_kill']}")


if __name__ == "__main__":
    main()
