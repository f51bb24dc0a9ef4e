"""The tables of docs/results.md, from the files ``benchmarks/paper_scale_sim.sh OUT`` wrote.

python benchmarks/results_tables.py OUT
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from magvla_model.metrics import markdown_table

HEADS = {"act": "ACT", "mlp": "MLP", "diffusion": "Diffusion", "flow": "Flow"}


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
            r = json.loads(path.read_text())
            t = r["median_transport_time_s"]
            print(
                f"| {name} | {task} | {r['trials']} | {100 * r['approach_success_rate']:.0f}% | "
                f"{100 * r['transport_success_rate']:.0f}% | {'-' if t is None else f'{t:.1f}'} |"
            )
    print("\n| head | train steps | train time (s) | final val RMSE |")
    print("|---|---:|---:|---:|")
    for head, name in HEADS.items():
        path = out / f"train_{head}.json"
        if path.is_file() and path.stat().st_size:
            r = json.loads(path.read_text())
            print(f"| {name} | {r['steps']} | {r.get('wall_s', 0):.0f} | {r['val']['rmse_overall']:.2f} |")


if __name__ == "__main__":
    main()
