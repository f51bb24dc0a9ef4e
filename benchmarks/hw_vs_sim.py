"""Closed-loop success of one policy on the simulated rig and on the lab rig's code path, the same layouts side by side
(docs/results.md, "The lab rig's code path in closed loop").

    sim:       magvla_model.rollout.run_trial — the simulator stepped in simulated time, frames rendered in-process
    hardware:  magvla_model.hw_rollout.control_loop — the code `magvla rollout --backend hardware` runs, on the wall
               clock, with the REAL ``sensapex`` and ``pyOpenHaptics`` packages over the C stand-ins and a REAL
               ``cv2.VideoCapture`` (FFmpeg) reading the microscope from a pipe, all fed by the simulator
               (``tests/stubs/sim_bridge.py``); the dead-man key is held until the simulator says the trial is over

Both score from the simulator's ground truth (engaged; delivered and held ``hold_s`` in the goal; at most
``max_duration_s`` of simulated time). The hardware rate is compared with the sim rate's 95 % Wilson interval.

    python benchmarks/hw_vs_sim.py RUN --task A --trials 20 --out OUT/hw_vs_sim_A.json
    python benchmarks/hw_vs_sim.py OUT/hw_vs_sim_A.json OUT/hw_vs_sim_B.json ... --table      (the markdown rows)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import yaml  # noqa: E402

EXAMPLE = ROOT / "docs" / "examples" / "rig.yaml"


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson score interval of a success rate."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


class _HeldUntilDone:
    """The operator at the terminal: SPACE once per poll round (a held key), ``q`` when the simulator says done."""

    def __init__(self, sim: Any, max_duration_s: float, hold_s: float) -> None:
        self.sim, self.max_duration_s, self.hold_s = sim, max_duration_s, hold_s
        self._sent = False
        self.t_start_s: float | None = None

    def poll(self) -> str | None:
        if self._sent:  # one key per tick: the loop polls until None
            self._sent = False
            return None
        self._sent = True
        with self.sim.lock:
            rig = self.sim.rig
            if self.t_start_s is None:
                self.t_start_s = rig.t_s
            over = rig.t_s - self.t_start_s >= self.max_duration_s
            done = over or rig.ground_truth.held_in_goal(rig.t_s, self.hold_s)
        return "q" if done else " "


def hardware_trial(policies: list[Any], task: str, seed: int, max_duration_s: float, hold_s: float) -> dict:
    """One trial through the lab rig's code path (module docstring)."""
    from magvla_data.prompts import assign_prompt
    from magvla_data.rig.config import load_rig_config
    from magvla_data.rig.hardware import HardwareRig
    from magvla_data.rig.limits import SafetyLimits
    from magvla_model.hw_rollout import control_loop
    from magvla_model.runtime import PolicyController
    from tests.stubs import TouchStand, UmpStand
    from tests.stubs.sim_bridge import FFMPEG_OPTIONS, SimBridge

    os.environ["OPENCV_FFMPEG_CAPTURE_OPTIONS"] = FFMPEG_OPTIONS
    with tempfile.TemporaryDirectory(prefix="magvla-hw-vs-sim-") as tmp:
        fifo = Path(tmp) / "microscope.mjpeg"
        data = yaml.safe_load(EXAMPLE.read_text())
        data["camera"] |= {"source": str(fifo), "backend": "ffmpeg"}
        data |= {"simulator": {"task": task, "seed": seed, "takeover_stall_s": 1e6}}  # the hands stay off
        path = Path(tmp) / "rig.yaml"
        path.write_text(yaml.safe_dump(data))
        config = load_rig_config(path)
        ump = UmpStand({m.device_id: (10000.0, 10000.0, 5000.0) for m in config.manipulators})
        touch = TouchStand([h.name for h in config.haptics])
        bridge = SimBridge(config, ump.devices, touch, fifo, role="takeover").start(running=False)
        keys = _HeldUntilDone(bridge.sim, max_duration_s, hold_s)
        try:
            with HardwareRig(config, haptics=False) as rig:
                prompt = assign_prompt(task, f"rollout-{seed}", 0, split="test").text  # the sim rollout's prompt
                controller = PolicyController(policies, prompt, seed=seed)
                bridge.go()
                ran = control_loop(
                    rig.manipulators,
                    rig.camera,
                    controller,
                    SafetyLimits.of_mappings(rig.config.mapping),
                    keys,
                    max_duration_s + 30.0,  # the simulator's clock ends the trial (a starved loop runs behind)
                    um_per_tick=rig.config.um_per_tick,
                )
        finally:
            bridge.close()
            ump.close()
            touch.close()
        xy = np.array([p[1] for p in bridge.positions])
        with bridge.sim.lock:
            gt, t_s = bridge.sim.rig.ground_truth, bridge.sim.rig.t_s - (keys.t_start_s or 0.0)
        return {
            "seed": seed,
            "approach_success": bool(gt.approach_success),
            "transport_success": bool(gt.transport_success),
            "approach_time_s": gt.approach_time_s,
            "transport_time_s": gt.transport_time_s,
            "duration_s": round(t_s, 3),
            "steps": ran.steps,
            "inferences": ran.inferences,
            "ended_by": ran.ended_by,
            "moved_ticks": round(float(np.abs(xy - xy[0]).max()), 1),  # the farthest an arm went from the layout
        }


def sim_trial(policies: list[Any], task: str, seed: int, max_duration_s: float, hold_s: float) -> dict:
    from magvla_model.rollout import RolloutConfig, run_trial

    config = RolloutConfig(task=task, trials=1, max_duration_s=max_duration_s, hold_s=hold_s)
    t = run_trial(policies, config, seed)
    return {
        "seed": seed,
        "approach_success": t.approach_success,
        "transport_success": t.transport_success,
        "approach_time_s": t.approach_time_s,
        "transport_time_s": t.transport_time_s,
        "duration_s": round(t.duration_s, 3),
        "steps": t.steps,
    }


def compare(run: Path, task: str, trials: int, first_seed: int, max_duration_s: float, hold_s: float) -> dict:
    from magvla_model.evaluate import policy_dir
    from magvla_model.policy import MagVLAPolicy

    policies = [MagVLAPolicy.from_pretrained(policy_dir(run))]
    out: dict[str, Any] = {"run": str(run), "task": task, "max_duration_s": max_duration_s, "hold_s": hold_s}
    for backend, trial in (("sim", sim_trial), ("hardware", hardware_trial)):
        started = time.monotonic()
        results = []
        for seed in range(first_seed, first_seed + trials):
            results.append(trial(policies, task, seed, max_duration_s, hold_s))
            print(f"{backend} {task} {seed}: {results[-1]}", file=sys.stderr)
        out[backend] = {"results": results, "wall_s": round(time.monotonic() - started, 1)}
        for outcome in ("approach", "transport"):
            k = sum(r[f"{outcome}_success"] for r in results)
            out[backend][f"{outcome}_success_rate"] = k / trials
            out[backend][f"{outcome}_interval95"] = [round(v, 4) for v in wilson(k, trials)]
    for outcome in ("approach", "transport"):
        lo, hi = out["sim"][f"{outcome}_interval95"]
        out[f"{outcome}_hardware_within_sim_interval"] = lo <= out["hardware"][f"{outcome}_success_rate"] <= hi
    out["same_outcome_trials"] = sum(
        (s["approach_success"], s["transport_success"]) == (h["approach_success"], h["transport_success"])
        for s, h in zip(out["sim"]["results"], out["hardware"]["results"], strict=True)
    )
    return out


def table(paths: list[Path]) -> str:
    rows = [
        "| task | trials | sim: approach / transport (95 % interval of transport) | lab rig's code path: approach / "
        "transport | within the interval | same outcome |",
        "|---|---:|---|---|---|---:|",
    ]
    for path in paths:
        r = json.loads(path.read_text())
        s, h, n = r["sim"], r["hardware"], len(r["sim"]["results"])
        lo, hi = s["transport_interval95"]
        ok = r["approach_hardware_within_sim_interval"] and r["transport_hardware_within_sim_interval"]
        rows.append(
            f"| {r['task']} | {n} | {s['approach_success_rate']:.0%} / {s['transport_success_rate']:.0%} "
            f"({lo:.0%}–{hi:.0%}) | {h['approach_success_rate']:.0%} / {h['transport_success_rate']:.0%} | "
            f"{'yes' if ok else 'no'} | {r['same_outcome_trials']}/{n} |"
        )
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", nargs="+", type=Path, help="a run folder; with --table, result JSONs")
    parser.add_argument("--task", default="A", choices=("A", "B", "C"))
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=10000, help="unseen layouts start at 10000")
    parser.add_argument("--max-duration", type=float, default=60.0, help="simulated seconds per trial")
    parser.add_argument("--hold", type=float, default=0.5, help="seconds the cargo stays in the goal")
    parser.add_argument("--out", type=Path, help="the result JSON (default: stdout)")
    parser.add_argument("--table", action="store_true", help="print the markdown table of result JSONs")
    args = parser.parse_args()
    if args.table:
        print(table(args.paths))
        return
    result = compare(args.paths[0], args.task, args.trials, args.first_seed, args.max_duration, args.hold)
    text = json.dumps(result, indent=1)
    if args.out is None:
        print(text)
        return
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(text)
    with contextlib.suppress(FileNotFoundError):
        args.out.unlink()
    tmp.rename(args.out)


if __name__ == "__main__":
    main()
