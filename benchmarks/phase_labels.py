"""Phase-label accuracy on simulated sessions: every task, every operator style.

    python benchmarks/phase_labels.py [--per-style 3] [--max-duration 60] [--json]

Records ``per-style`` episodes for each of the 4 operator styles on each task (36 by default), labels them with
``magvla label-phases``'s labeller and compares with the simulator's ground truth: frame accuracy and switch-time
error, per task and per style, and how many episodes the labeller flags for review.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from magvla_data.labels import label_file
from magvla_data.record.session import Session
from magvla_data.record.sim_recorder import SimRecordConfig, record_sim_session
from magvla_data.sim.operator import STYLES


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--per-style", type=int, default=3)
    parser.add_argument("--max-duration", type=float, default=60.0, help="longest episode, s (the suite's run: 3)")
    parser.add_argument("--tasks", default="ABC", help="the tasks to record (the suite's run: A)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="magvla-labels-")) / "RAW"
    rows = []
    try:
        start = time.monotonic()
        seed = 100
        for task in args.tasks:
            for style in STYLES:
                record_sim_session(
                    root,
                    SimRecordConfig(
                        task=task,
                        episodes=args.per_style,
                        seed=seed,
                        style=style,
                        jpeg_quality=70,
                        max_duration_s=args.max_duration,
                    ),
                )
                seed += args.per_style
        record_s = time.monotonic() - start
        session = Session.open(root)
        start = time.monotonic()
        for entry in session.episodes:
            labels = label_file(session.path_of(entry))
            gt = labels.ground_truth or {}
            rows.append(
                {
                    "task": entry.task,
                    "style": (entry.summary or {}).get("style"),
                    "frames": labels.frames,
                    "accuracy": gt.get("frame_accuracy"),
                    "error_s": gt.get("switch_time_error_s"),
                    "confidence": labels.confidence,
                    "flagged": bool(labels.low_confidence),
                }
            )
        label_s = time.monotonic() - start
    finally:
        shutil.rmtree(root.parent, ignore_errors=True)

    def stats(group: list[dict]) -> dict[str, float]:
        frames = np.array([r["frames"] for r in group])
        acc = np.array([r["accuracy"] for r in group])
        err = np.array([r["error_s"] for r in group if r["error_s"] is not None])
        return {
            "episodes": len(group),
            "frame_accuracy": round(float((acc * frames).sum() / frames.sum()), 4),
            "worst_episode_accuracy": round(float(acc.min()), 4),
            "switch_error_median_s": round(float(np.median(err)), 3) if len(err) else None,
            "switch_error_max_s": round(float(err.max()), 3) if len(err) else None,
            "flagged": sum(r["flagged"] for r in group),
        }

    by_task, by_style = defaultdict(list), defaultdict(list)
    for r in rows:
        by_task[r["task"]].append(r)
        by_style[r["style"]].append(r)
    result = {
        "overall": stats(rows),
        "per_task": {t: stats(g) for t, g in sorted(by_task.items())},
        "per_style": {s: stats(g) for s, g in sorted(by_style.items())},
        "record_s": round(record_s, 1),
        "label_s_per_episode": round(label_s / len(rows), 2),
    }
    if args.json:
        print(json.dumps(result))
        return
    print(
        f"{'group':<12}{'episodes':>9}{'frame acc':>11}{'worst ep':>10}{'median err s':>14}{'max err s':>11}"
        f"{'flagged':>9}"
    )
    for name, s in [("all", result["overall"]), *result["per_task"].items(), *result["per_style"].items()]:
        print(
            f"{name:<12}{s['episodes']:>9}{s['frame_accuracy']:>11.4f}{s['worst_episode_accuracy']:>10.4f}"
            f"{s['switch_error_median_s']!s:>14}{s['switch_error_max_s']!s:>11}{s['flagged']:>9}"
        )
    print(f"recording {result['record_s']} s; labelling {result['label_s_per_episode']} s per episode")


if __name__ == "__main__":
    main()
