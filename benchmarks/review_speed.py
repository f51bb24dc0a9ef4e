"""How fast is ``magvla review`` on a real session? The list, an episode's first frame, its timeline, and seeking,
over HTTP from the real server, beside the obvious way to get the same from the CLI's code.

    python benchmarks/review_speed.py RAW [--episodes 5] [--seeks 50] [--seed 0] [--json]

Measured, each from a fresh server (nothing cached) over the session at RAW:
- ``list``: ``GET /api/episodes`` as the page loads it (the rows with their flags; the integrity check runs in the
  background), against ``episode_rows`` (what ``magvla episodes`` does: every finished episode read in full);
- ``first_frame``: ``GET .../frames/0`` of an episode not read yet (what the page shows first), against reading
  the episode in full (``read_episode``) for it, over ``--episodes`` episodes drawn with ``--seed``;
- ``timeline``: ``GET /api/episodes/S/I`` of the same episodes (the whole episode read: paths, phases, speed);
- ``seek``: ``GET .../frames/K`` for ``--seeks`` random frames of an episode on screen, against decoding them
  from the file again (``read_episode`` + the frame).
The goals (issue 39): the list <= 1 s, the first frame <= 300 ms, a seek <= 150 ms, on a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import random
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np

from magvla_data.episodes import episode_rows
from magvla_data.record.reader import read_episode
from magvla_data.review.server import ReviewServer
from magvla_data.review.state import ReviewState

GOALS_MS = {"list": 1000.0, "first_frame": 300.0, "seek": 150.0}


def _get(server: ReviewServer, path: str) -> tuple[float, bytes]:
    t = time.perf_counter()
    with urllib.request.urlopen(f"http://127.0.0.1:{server.port}{path}?token={server.token}", timeout=120) as r:
        body = r.read()
    return (time.perf_counter() - t) * 1000, body


def _stats(ms: list[float]) -> dict[str, float]:
    return {"p50_ms": round(float(np.percentile(ms, 50)), 1), "p95_ms": round(float(np.percentile(ms, 95)), 1)}


def _timed_ms(fn: Any) -> tuple[float, Any]:
    t = time.perf_counter()
    out = fn()
    return (time.perf_counter() - t) * 1000, out


def measure(raw: Path, episodes: int, seeks: int, seed: int) -> dict[str, Any]:
    rng = random.Random(seed)
    with ReviewServer(ReviewState([raw])) as server:
        list_ms, body = _get(server, "/api/episodes")
    rows = [r for r in json.loads(body)["episodes"] if r["recorded_status"] != "recording" and r["frames"]]
    baseline_list_ms, _ = _timed_ms(lambda: episode_rows([raw]))
    picked = rng.sample(rows, min(episodes, len(rows)))
    first, first_base, timeline, seek, seek_base = [], [], [], [], []
    for row in picked:
        with ReviewServer(ReviewState([raw])) as server:  # a fresh start: its integrity checks running
            where = f"/api/episodes/{row['session_id']}/{row['index']}"
            first.append(_get(server, f"{where}/frames/0")[0])
            timeline.append(_get(server, where)[0])
            for k in rng.sample(range(row["frames"]), min(seeks, row["frames"])):
                seek.append(_get(server, f"{where}/frames/{k}")[0])
        ms, episode = _timed_ms(lambda row=row: read_episode(Path(row["file"])))
        first_base.append(ms)
        k = rng.randrange(row["frames"])
        seek_base.append(_timed_ms(lambda row=row, k=k: read_episode(Path(row["file"])).frames[k].decode())[0])
        del episode
    out: dict[str, Any] = {
        "session": str(raw),
        "episodes_in_session": len(json.loads(body)["episodes"]),
        "list": {"ms": round(list_ms, 1), "episode_rows_ms": round(baseline_list_ms, 1)},
        "first_frame": _stats(first) | {"read_episode_" + k: v for k, v in _stats(first_base).items()},
        "timeline": _stats(timeline),
        "seek": _stats(seek) | {"read_episode_" + k: v for k, v in _stats(seek_base).items()},
        "episodes_measured": len(picked),
        "seeks_measured": len(seek),
    }
    out["within_goals"] = {
        "list": out["list"]["ms"] <= GOALS_MS["list"],
        "first_frame": out["first_frame"]["p95_ms"] <= GOALS_MS["first_frame"],
        "seek": out["seek"]["p95_ms"] <= GOALS_MS["seek"],
    }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("raw", type=Path, help="A recorded session folder.")
    parser.add_argument("--episodes", type=int, default=5, help="Episodes whose first frame and timeline are timed.")
    parser.add_argument("--seeks", type=int, default=50, help="Random frames fetched per episode.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="Print the result as JSON.")
    args = parser.parse_args()
    result = measure(args.raw, args.episodes, args.seeks, args.seed)
    if args.json:
        print(json.dumps(result))
        return
    print(f"{result['session']}: {result['episodes_in_session']} episodes")
    print(f"  list          {result['list']['ms']:8.1f} ms   (episode_rows {result['list']['episode_rows_ms']:.1f} ms)")
    for key in ("first_frame", "timeline", "seek"):
        r = result[key]
        base = f"   (read_episode p50 {r['read_episode_p50_ms']:.1f} ms)" if "read_episode_p50_ms" in r else ""
        print(f"  {key:12s}  p50 {r['p50_ms']:7.1f} ms  p95 {r['p95_ms']:7.1f} ms{base}")
    print(f"  within the goals: {result['within_goals']}")


if __name__ == "__main__":
    main()
