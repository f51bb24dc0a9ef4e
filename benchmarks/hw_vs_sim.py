"""Closed-loop success of one policy on the simulated rig and on the lab rig's code path, the same layouts side by side
(docs/results.md, "The lab rig's code path in closed loop").

    sim:       magvla_model.rollout.run_trial — the simulator stepped in simulated time, frames rendered in-process
    hardware:  magvla_model.hw_rollout.control_loop — the code `magvla rollout --backend hardware` runs, on the wall
               clock, with the REAL ``sensapex`` and ``pyOpenHaptics`` packages over the C stand-ins and a REAL
               ``cv2.VideoCapture`` (FFmpeg) reading the microscope from a pipe, all fed by the simulator
               (``tests/stubs/sim_bridge.py``); the dead-man key is held until the simulator says the trial is over

Both score from the simulator's ground truth (engaged; delivered and held ``hold_s`` in the goal; at most
``max_duration_s`` of simulated time). The hardware rate is compared with the sim rate's 95 % Wilson interval.

    python benchmarks/hw_vs_sim.py RUN --backend sim --task A --trials 20 --out OUT          (OUT/sim_A.json)
    python benchmarks/hw_vs_sim.py RUN --backend hardware --task A --trials 20 --out OUT     (OUT/hardware_A.json)
    python benchmarks/hw_vs_sim.py OUT --table                                               (the markdown rows)

The sim backend is deterministic and may run beside anything; the hardware backend runs on the wall clock (give it
a quiet machine: one process, about one core).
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
from collections.abc import Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402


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


@contextlib.contextmanager
def _environment(name: str, value: str) -> Iterator[None]:
    """``name`` set to ``value`` for the block, then as it was: OpenCV reads its FFmpeg options at every open, and
    the bridge's (a live MJPEG stream) would make a later open of a video file in this process read no frame."""
    before = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = before


def hardware_trial(policies: list[Any], task: str, seed: int, max_duration_s: float, hold_s: float) -> dict:
    """One trial through the lab rig's code path (module docstring)."""
    from magvla_data.prompts import assign_prompt
    from magvla_data.rig.config import load_rig_config
    from magvla_data.rig.hardware import HardwareRig
    from magvla_data.rig.limits import SafetyLimits
    from magvla_model.hw_rollout import control_loop
    from magvla_model.runtime import PolicyController
    from tests.stubs import TouchStand, UmpStand
    from tests.stubs.sim_bridge import FFMPEG_OPTIONS, SimBridge, bridged_rig_yaml

    with (
        _environment("OPENCV_FFMPEG_CAPTURE_OPTIONS", FFMPEG_OPTIONS),
        tempfile.TemporaryDirectory(prefix="magvla-hw-vs-sim-") as tmp,
    ):
        simulator = {"task": task, "seed": seed, "takeover_stall_s": 1e6}  # the hands stay off
        path, fifo = bridged_rig_yaml(Path(tmp), simulator=simulator)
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
    from magvla_model.rollout import run_trial
    from magvla_model.rollout_config import RolloutConfig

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


BACKENDS = {"sim": sim_trial, "hardware": hardware_trial}


def run_backend(
    run: Path, backend: str, task: str, trials: int, first_seed: int, max_duration_s: float, hold_s: float
) -> dict:
    """``trials`` layouts from ``first_seed`` through one backend: per-trial outcomes, rates, 95 % intervals."""
    from magvla_model.evaluate import policy_dir
    from magvla_model.policy import MagVLAPolicy

    policies = [MagVLAPolicy.from_pretrained(policy_dir(run))]
    out: dict[str, Any] = {"run": str(run), "backend": backend, "task": task, "max_duration_s": max_duration_s}
    out["hold_s"], started, results = hold_s, time.monotonic(), []
    for seed in range(first_seed, first_seed + trials):
        results.append(BACKENDS[backend](policies, task, seed, max_duration_s, hold_s))
        print(f"{backend} {task} {seed}: {results[-1]}", file=sys.stderr)
    out |= {"results": results, "wall_s": round(time.monotonic() - started, 1)}
    for outcome in ("approach", "transport"):
        k = sum(r[f"{outcome}_success"] for r in results)
        out[f"{outcome}_success_rate"] = k / trials
        out[f"{outcome}_interval95"] = [round(v, 4) for v in wilson(k, trials)]
    return out


def compare(sim: dict, hardware: dict) -> dict:
    """The hardware rates against the sim rates' 95 % intervals, on the same layouts."""
    seeds = [r["seed"] for r in sim["results"]]
    if seeds != [r["seed"] for r in hardware["results"]] or sim["task"] != hardware["task"]:
        raise ValueError("the two backends ran different layouts")
    out: dict[str, Any] = {"task": sim["task"], "trials": len(seeds), "layouts": [seeds[0], seeds[-1]]}
    for outcome in ("approach", "transport"):
        lo, hi = sim[f"{outcome}_interval95"]
        rate = hardware[f"{outcome}_success_rate"]
        out[outcome] = {"sim": sim[f"{outcome}_success_rate"], "sim_interval95": [lo, hi], "hardware": rate}
        out[outcome]["hardware_within_sim_interval"] = lo <= rate <= hi
    out["same_outcome_trials"] = sum(
        (s["approach_success"], s["transport_success"]) == (h["approach_success"], h["transport_success"])
        for s, h in zip(sim["results"], hardware["results"], strict=True)
    )
    return out


def table(folder: Path) -> str:
    """The markdown rows of ``folder``'s sim_T.json / hardware_T.json pairs."""
    rows = [
        "| task | layouts | sim: approach / transport | 95 % interval (transport) | lab rig's code path: approach / "
        "transport | within the intervals | same outcome |",
        "|---|---|---|---|---|---|---:|",
    ]
    for task in ("A", "B", "C"):
        paths = [folder / f"{backend}_{task}.json" for backend in BACKENDS]
        if not all(p.is_file() for p in paths):
            continue
        c = compare(*(json.loads(p.read_text()) for p in paths))
        a, t = c["approach"], c["transport"]
        ok = a["hardware_within_sim_interval"] and t["hardware_within_sim_interval"]
        lo, hi = t["sim_interval95"]
        rows.append(
            f"| {task} | {c['layouts'][0]}–{c['layouts'][1]} | {a['sim']:.0%} / {t['sim']:.0%} | {lo:.0%}–{hi:.0%} | "
            f"{a['hardware']:.0%} / {t['hardware']:.0%} | {'yes' if ok else 'no'} | {c['same_outcome_trials']}/"
            f"{c['trials']} |"
        )
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", type=Path, help="a run folder; with --table, the folder of result JSONs")
    parser.add_argument("--backend", default="sim", choices=tuple(BACKENDS))
    parser.add_argument("--task", default="A", choices=("A", "B", "C"))
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=10000, help="unseen layouts start at 10000")
    parser.add_argument("--max-duration", type=float, default=60.0, help="simulated seconds per trial")
    parser.add_argument("--hold", type=float, default=0.5, help="seconds the cargo stays in the goal")
    parser.add_argument("--out", type=Path, help="folder of the result JSONs (BACKEND_TASK.json); default: stdout")
    parser.add_argument("--table", action="store_true", help="print the markdown table of a folder's results")
    args = parser.parse_args()
    if args.table:
        print(table(args.path))
        return
    result = run_backend(args.path, args.backend, args.task, args.trials, args.first_seed, args.max_duration, args.hold)
    text = json.dumps(result, indent=1)
    if args.out is None:
        print(text)
        return
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"{args.backend}_{args.task}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text)
    tmp.replace(path)


if __name__ == "__main__":
    main()
