"""The tables of docs/results.md's corrections section from what ``benchmarks/corrections_sim.sh OUT`` wrote.

python benchmarks/corrections_tables.py OUT [STEPS]
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() and path.stat().st_size else None


def operator_time_s(root: Path) -> dict[str, float]:
    """Per task, the operator time a session holds: each finished episode's kept span (its curation trim)."""
    trims: dict[int, float] = {}
    curation = root / "curation.json"
    if curation.is_file():
        for d in json.loads(curation.read_text())["decisions"]:
            if d["action"] == "trim":
                trims[d["episode"]] = d["start_s"] or 0.0
    out: Counter[str] = Counter()
    for e in json.loads((root / "session.json").read_text())["episodes"]:
        if e["status"] in ("complete", "timeout"):
            out[e["task"]] += (e["duration_s"] or 0.0) - trims.get(e["index"], 0.0)
    return dict(out)


def main(out: Path, steps: int) -> None:
    print("Correction rollouts (the base policy on layouts 20000+ with --corrections):\n")
    print("| round | task | trials | policy transport before takeover | takeovers | triggers | operator finished |")
    print("|---|---|---:|---:|---:|---|---:|")
    for corr in sorted(out.glob("corrections_*_[ABC].json")):
        s = json.loads(corr.read_text())
        taken = [r for r in s["results"] if r["takeover_s"] is not None]
        triggers = ", ".join(f"{k} {n}" for k, n in sorted(Counter(r["trigger"] for r in taken).items()))
        done = sum(bool(r["operator_success"]) for r in taken)
        print(
            f"| {corr.stem.split('_')[1]} | {s['task']} | {s['trials']} | {100 * s['transport_success_rate']:.0f}% | "
            f"{len(taken)} | {triggers} | {done} |"
        )
    print("\nOperator time added (s, per task):\n")
    print("| data | A | B | C | episodes |")
    print("|---|---:|---:|---:|---:|")
    for name in [*sorted(p.name for p in out.glob("CORR[0-9]*")), "DEMO"]:
        root = out / name
        if (root / "session.json").is_file():
            t = operator_time_s(root)
            n = len(json.loads((root / "session.json").read_text())["episodes"])
            print(f"| {name} | " + " | ".join(f"{t.get(k, 0.0):.0f}" for k in "ABC") + f" | {n} |")
    print("\nClosed loop on the unseen layouts 10000+ (approach / transport):\n")
    print("| policy | A | B | C | mean transport |")
    print("|---|---|---|---|---:|")
    runs = [f"act{steps}", *sorted(p.name.removeprefix("RUN_") for p in out.glob("RUN_corr[0-9]*")), "demo"]
    for run in runs:
        cells = [_load(out / f"eval_{run}_{t}.json") for t in "ABC"]
        if not any(cells):
            continue
        text = [
            "—" if c is None else f"{100 * c['approach_success_rate']:.0f}% / {100 * c['transport_success_rate']:.0f}%"
            for c in cells
        ]
        done = [c["transport_success_rate"] for c in cells if c is not None]
        print(f"| {run} | " + " | ".join(text) + f" | {100 * sum(done) / len(done):.0f}% |")


if __name__ == "__main__":
    main(Path(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 2000)
