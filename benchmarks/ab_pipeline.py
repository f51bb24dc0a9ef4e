"""The data pipeline's speed for an A/B of two versions of the code: record, label and build the same session.

    git worktree add /tmp/old <rev>
    (cd /tmp/old && PYTHONPATH=/tmp/old python /path/to/benchmarks/ab_pipeline.py OUT_OLD)
    PYTHONPATH=. python benchmarks/ab_pipeline.py OUT_NEW

Run the two alternately on the same machine (their ratio is the result; the machine's load cancels out).
Records 2 episodes per task (seeds 300+; --episodes, --max-duration), labels them and builds the dataset into OUT
(new, or empty); prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def main() -> None:
    import magvla_data
    from magvla_data.dataset.build import BuildConfig, build_dataset
    from magvla_data.labels import label_file
    from magvla_data.record.session import Session
    from magvla_data.record.sim_recorder import SimRecordConfig, record_sim_session

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="a new (or empty) folder for the session and the dataset")
    parser.add_argument("--episodes", type=int, default=2, help="episodes per task")
    parser.add_argument("--max-duration", type=float, default=60.0, help="longest episode, s")
    parser.add_argument("--json", action="store_true", help="(the one line printed is JSON anyway)")
    args = parser.parse_args()
    out: Path = args.out
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        print(f"ab_pipeline.py: error: {out}: not empty; give a new folder (nothing in it is removed)", file=sys.stderr)
        sys.exit(2)
    raw = out / "RAW"
    start = time.perf_counter()
    for task in "ABC":
        record_sim_session(
            raw, SimRecordConfig(task=task, episodes=args.episodes, seed=300, max_duration_s=args.max_duration)
        )
    record_s = time.perf_counter() - start
    with Session.open(raw) as session:
        paths = [session.path_of(e) for e in session.episodes]
        sim_s = sum(e.duration_s for e in session.episodes)
    start = time.perf_counter()
    for path in paths:
        label_file(path)
    label_s = time.perf_counter() - start
    start = time.perf_counter()
    summary = build_dataset([raw], out / "DS", BuildConfig(include_timeout=True))
    build_s = time.perf_counter() - start
    frames = sum(summary["frames"].values())
    print(
        json.dumps(
            {
                "code": str(Path(magvla_data.__file__).parent.parent),
                "record_x_real_time": round(sim_s / record_s, 2),
                "label_s_per_episode": round(label_s / len(paths), 3),
                "build_ms_per_frame": round(1000 * build_s / frames, 2),
                "frames": frames,
            }
        )
    )


if __name__ == "__main__":
    main()
