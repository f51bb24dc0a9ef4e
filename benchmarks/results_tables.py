"""The tables of docs/results.md, from the files ``benchmarks/paper_scale_sim.sh OUT`` wrote.

python benchmarks/results_tables.py OUT
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from magvla_model.tables import markdown_table

HEADS = {"act": "ACT", "mlp": "MLP", "diffusion": "Diffusion", "flow": "Flow"}


def rollout_row(name: str, r: dict) -> str:
    t = r["median_transport_time_s"]
    return (
        f"| {name} | {r['task']} | {r['trials']} | {100 * r['approach_success_rate']:.0f}% | "
        f"{100 * r['transport_success_rate']:.0f}% | {'-' if t is None else f'{t:.1f}'} |"
    )


def main() -> None:
    out = Path(sys.argv[1])
    build = json.loads((out / "build.json").read_text())
    print(f"Dataset: episodes {build['episodes']}, frames {build['frames']}\n")
    metrics = json.loads((out / "eval" / "metrics.json").read_text())
    print(markdown_table(metrics))
    print("\n| head | task | trials | approach success | transport success | median transport time (s) |")
    print("|---|---|---:|---:|---:|---:|")
    for head, name in HEADS.items():
        for task in "ABC":
            path = out / f"rollout_{head}_{task}.json"
            if not path.is_file():
                continue
            print(rollout_row(name, json.loads(path.read_text())))
    print("\n| head | train steps | train time (s) | final val RMSE |")
    print("|---|---:|---:|---:|")
    for head, name in HEADS.items():
        path = out / f"train_{head}.json"
        if path.is_file() and path.stat().st_size:
            r = json.loads(path.read_text())
            print(f"| {name} | {r['steps']} | {r.get('wall_s', 0):.0f} | {r['val']['rmse_overall']:.2f} |")
    steps = out / "eval_steps" / "metrics.json"
    if steps.is_file():  # ACT trained longer
        print("\nACT by training steps (test split):\n")
        print(markdown_table(json.loads(steps.read_text())))
        for path in sorted(out.glob("train_act[0-9]*.json")):
            r = json.loads(path.read_text())
            rmse = r["val"]["rmse_overall"]
            print(f"- {path.stem}: {r['steps']} steps, {r.get('wall_s', 0):.0f} s, val RMSE {rmse:.2f}")
        for path in sorted(out.glob("rollout_act[0-9]*_[ABC].json")):
            print(rollout_row("ACT " + path.stem.split("_")[1].removeprefix("act"), json.loads(path.read_text())))


if __name__ == "__main__":
    main()
