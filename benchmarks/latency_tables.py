"""The tables of docs/results.md's latency section from what ``benchmarks/latency_sim.sh OUT`` wrote.

python benchmarks/latency_tables.py OUT
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _rates(path: Path) -> tuple[float, float, dict[str, float]] | None:
    if not path.is_file():
        return None
    s = json.loads(path.read_text())
    return s["approach_success_rate"], s["transport_success_rate"], s["inference_ms"]


def _cell(rates: tuple[float, float, dict[str, float]] | None) -> str:
    return "—" if rates is None else f"{100 * rates[0]:.0f}% / {100 * rates[1]:.0f}%"


def main(out: Path) -> None:
    latencies = sorted({int(p.name.split("_")[1]) for p in out.glob("latency_*_*_*.json")})
    print("| execution | latency | A: approach / transport | B | C | inference p50 (measured) |")
    print("|---|---|---|---|---|---|")
    for execution in ("ensemble", "newest", "chunk"):
        for latency in latencies:
            cells = [_rates(out / f"latency_{latency}_{execution}_{t}.json") for t in "ABC"]
            p50 = [c[2].get("p50") for c in cells if c is not None and c[2].get("count")]
            timing = f"{sum(p50) / len(p50):.1f} ms" if p50 else "—"
            print(f"| {execution} | {latency} ms | " + " | ".join(_cell(c) for c in cells) + f" | {timing} |")
    print()
    print("| frames at control time | A: approach / transport | B | C |")
    print("|---|---|---|---|")
    jpeg = [_rates(out / f"latency_0_ensemble_{t}.json") for t in "ABC"]
    raw = [_rates(out / f"uncompressed_{t}.json") for t in "ABC"]
    print("| uncompressed (before) | " + " | ".join(_cell(c) for c in raw) + " |")
    print("| the recorders' JPEG q85 (after) | " + " | ".join(_cell(c) for c in jpeg) + " |")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
