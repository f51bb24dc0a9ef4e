"""LeRobot's async inference with Mag-VLA against LeRobot's synchronous loop, on the simulated rig.

    python benchmarks/async_inference.py --policy RUN/policy [--duration 20] [--fps 10] [--task B] [--json]

    async: magvla-policy-server (its own process, on loopback) ◄── gRPC ──► LeRobot's RobotClient with magvla_sim
           (the client configured by docs/lerobot.md's robot_client command: chunks of the policy's length, an
           observation sent every control step)
    sync:  one process, every control step: observe ──► MagvlaPolicy.select_action ──► send_action (the loop of
           lerobot-rollout and lerobot-record's policy mode)

Measured, each way for ``--duration`` s after the first action: the control rate (actions applied per second,
against ``--fps``) and the action latency (async: from an observation's capture to its chunk's arrival at the
client, LeRobot's own timestamps; sync: from an observation's capture to its action's application). The async
client goes on applying queued actions while the server infers: its rate need not drop when inference is slow
(``--inference-ms``: each inference takes at least that long, each way, as a bigger model's would).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
DOCS = ROOT / "docs" / "lerobot.md"
CLIENT_MODULE = "lerobot.async_inference.robot_client"


def _documented_args(starts: str, skip: int, values: dict[str, str]) -> list[str]:
    """The options of docs/lerobot.md's command line that starts with ``starts`` (after its first ``skip`` words),
    each named in ``values`` given that value instead."""
    line = next(ln for ln in DOCS.read_text().splitlines() if ln.startswith(starts))
    out = []
    for arg in shlex.split(line)[skip:]:
        key = arg.split("=", 1)[0]
        out.append(f"{key}={values[key]}" if key in values else arg)
    return out


def documented_client_args(policy: Path, port: int, fps: int, task: str) -> list[str]:
    """docs/lerobot.md's ``robot_client`` command's options, with this run's policy, port, rate and task."""
    values = {
        "--pretrained_name_or_path": str(policy),
        "--server_address": f"127.0.0.1:{port}",
        "--fps": str(fps),
        "--robot.task": task,
    }
    return _documented_args(f".venv/bin/python -m {CLIENT_MODULE} ", 3, values)


def documented_server_args(port: int, fps: int) -> list[str]:
    """docs/lerobot.md's ``magvla-policy-server`` command's options, on this run's port and rate (loopback)."""
    return _documented_args(
        ".venv/bin/magvla-policy-server ", 1, {"--host": "127.0.0.1", "--port": str(port), "--fps": str(fps)}
    )


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _percentiles_ms(values_s: list[float]) -> dict[str, float]:
    if not values_s:
        return {"p50_ms": float("nan"), "p95_ms": float("nan")}
    ms = np.asarray(values_s) * 1e3
    return {"p50_ms": round(float(np.percentile(ms, 50)), 2), "p95_ms": round(float(np.percentile(ms, 95)), 2)}


def _rate_hz(times_s: list[float]) -> float:
    return round((len(times_s) - 1) / (times_s[-1] - times_s[0]), 2) if len(times_s) > 2 else float("nan")


def _start_server(port: int, fps: int, inference_s: float) -> subprocess.Popen[str]:
    cmd = [str(BIN / "magvla-policy-server"), *documented_server_args(port, fps), f"--inference_latency={inference_s}"]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _wait_for(server: subprocess.Popen[str]) -> None:
    assert server.stderr is not None
    said = []
    for line in server.stderr:  # LeRobot's logging: the line saying it listens
        said.append(line)
        if "PolicyServer started" in line:
            threading.Thread(target=server.stderr.read, daemon=True).start()  # drain the rest
            return
    raise SystemExit(f"magvla-policy-server did not start: {''.join(said)[-2000:]}")


def run_async(policy: Path, duration_s: float, fps: int, task: str, inference_s: float = 0.0) -> dict[str, Any]:
    port = _free_port()
    server = _start_server(port, fps, inference_s)  # it imports LeRobot while this process does
    try:
        import draccus
        import lerobot_robot_magvla  # noqa: F401  (--robot.type=magvla_sim)
        from lerobot.async_inference.configs import RobotClientConfig

        from magvla_data.dataset.lerobot_compat import timed_robot_client

        _wait_for(server)
        cfg = draccus.parse(RobotClientConfig, args=documented_client_args(policy, port, fps, task))
        client = timed_robot_client()(cfg)
        applied: list[float] = []
        send = client.robot.send_action

        def timed_send(action: dict[str, Any]) -> dict[str, Any]:
            done = send(action)
            applied.append(time.monotonic())
            return done

        client.robot.send_action = timed_send
        if not client.start():
            raise SystemExit("the robot client could not reach magvla-policy-server")
        threads = [
            threading.Thread(target=client.receive_actions, daemon=True),
            threading.Thread(target=client.control_loop, kwargs={"task": cfg.task}, daemon=True),
        ]
        for thread in threads:
            thread.start()
        deadline = time.monotonic() + 120
        while not applied and time.monotonic() < deadline:  # the first chunk (the policy loads on the server)
            time.sleep(0.01)
        time.sleep(duration_s)
        client.shutdown_event.set()
        threads[1].join(timeout=10)
        client.stop()
        threads[0].join(timeout=10)
    finally:
        server.terminate()
        server.wait(timeout=30)
    span = [t for t in applied if t <= applied[0] + duration_s] if applied else []
    return {
        "actions": len(applied),
        "control_hz": _rate_hz(span),
        "chunks": len(client.chunk_latency_s),
        "chunk_latency": _percentiles_ms(client.chunk_latency_s[1:]),  # the first waited for the policy to load
        "actions_per_chunk": cfg.actions_per_chunk,
    }


def run_sync(policy: Path, duration_s: float, fps: int, task: str, inference_s: float = 0.0) -> dict[str, Any]:
    from lerobot.async_inference.helpers import map_robot_keys_to_lerobot_features, raw_observation_to_observation
    from lerobot.utils.feature_utils import dataset_to_policy_features
    from lerobot_policy_magvla.modeling_magvla import MagvlaPolicy
    from lerobot_robot_magvla.config_magvla import MagvlaSimConfig
    from lerobot_robot_magvla.robots import MagvlaSim

    from magvla_data.contract import RECORD_QUALITY

    robot = MagvlaSim(MagvlaSimConfig(task=task))
    robot.connect()
    model = MagvlaPolicy.from_pretrained(policy)
    model.config.jpeg_quality = RECORD_QUALITY  # as the server serves it
    features = map_robot_keys_to_lerobot_features(robot)
    images = {k: f for k, f in dataset_to_policy_features(features).items() if k.startswith("observation.images")}
    names = list(robot.action_features)
    latency, applied = [], []
    period = 1.0 / fps
    try:
        start = time.monotonic()
        while time.monotonic() - start < duration_s:
            t0 = time.monotonic()
            raw = robot.get_observation()
            raw["task"] = "push the cargo into the goal"
            batch = raw_observation_to_observation(raw, features, images)
            action = model.select_action(batch)[0]
            time.sleep(max(0.0, inference_s - (time.monotonic() - t0)))  # --inference-ms: a slower model's step
            robot.send_action({n: float(v) for n, v in zip(names, action.tolist(), strict=True)})
            applied.append(time.monotonic())
            latency.append(applied[-1] - t0)
            time.sleep(max(0.0, period - (time.monotonic() - t0)))
    finally:
        robot.disconnect()
    return {"actions": len(applied), "control_hz": _rate_hz(applied), "step_latency": _percentiles_ms(latency[1:])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", type=Path, required=True, help="a saved Mag-VLA policy: RUN/policy")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds of control, each way")
    parser.add_argument("--fps", type=int, default=10, help="control rate (Mag-VLA's: its dataset's 10 Hz)")
    parser.add_argument("--task", default="B", choices=("A", "B", "C"), help="the simulated rig's task")
    parser.add_argument(
        "--inference-ms",
        type=float,
        default=0.0,
        help="the least time an inference takes, each way (a bigger model on this machine: the server's "
        "--inference_latency; the synchronous loop waits as long)",
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args()
    if not (args.policy / "config.json").is_file():
        parser.error(f"{args.policy}: not a saved policy folder (no config.json)")
    args.policy = args.policy.resolve()
    logs = Path(tempfile.mkdtemp(prefix="magvla-async-"))
    os.chdir(logs)  # LeRobot's server and client write their logs to logs/ under the folder they start in
    result = {
        "logs": str(logs / "logs"),
        "fps": args.fps,
        "duration_s": args.duration,
        "inference_ms_at_least": args.inference_ms,
        "async": run_async(args.policy, args.duration, args.fps, args.task, args.inference_ms / 1e3),
        "sync": run_sync(args.policy, args.duration, args.fps, args.task, args.inference_ms / 1e3),
    }
    sync_ms = result["sync"]["step_latency"]["p50_ms"]
    result["async_latency_over_sync"] = round(result["async"]["chunk_latency"]["p50_ms"] / sync_ms, 2)
    if args.json:
        print(json.dumps(result))
        return
    for way in ("async", "sync"):
        print(way, json.dumps(result[way]))
    print(f"async chunk latency / sync step latency (p50): {result['async_latency_over_sync']}")


if __name__ == "__main__":
    main()
