"""How often simulated episodes show the robot losing the cargo and getting it back (the simulator's own record).

    python benchmarks/contact_losses.py RAW [RAW2 ...] [--min-s 1.0] [--json]

A policy can only learn to recover from a lost cargo if its data show recoveries. For every kept span of every
finished episode of simulated sessions (``/sim/ground_truth``: robot-cargo contact at every physics step), per task:

- ``lose_contact``: episodes that, after their first contact, lose it for longer than ``--min-s`` (and how many
  such losses, how many of them regained before the episode ends);
- ``no_contact_share``: the share of the time after the first contact spent without contact;
- ``start_without_contact`` and ``start_in_transport``: episodes whose kept span starts without contact, and of
  those, how many start after the simulator's phase had already switched to transport (the cargo had been engaged
  and was then lost). For intervention episodes (``rollout --corrections``) the kept span starts at the takeover,
  so these say what state the policy left the operator in.

docs/results.md ("DAgger with the token policy's own corrections") uses it on the paper-scale session and on
the token policy's corrections. Real sessions (no ground truth) are skipped and counted.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from magvla_data.record.curation import Curation
from magvla_data.record.reader import read_episode
from magvla_data.record.session import FINISHED, Session
from magvla_data.sim.rig import TRANSPORT


def _spans_without(t_s: np.ndarray, contact: np.ndarray) -> list[tuple[float, float | None]]:
    """(start, end) of every stretch without contact after the first contact; end None if never regained."""
    first = int(np.argmax(contact))
    spans: list[tuple[float, float | None]] = []
    start: float | None = None
    for t, c in zip(t_s[first:], contact[first:], strict=True):
        if not c and start is None:
            start = float(t)
        elif c and start is not None:
            spans.append((start, float(t)))
            start = None
    if start is not None:
        spans.append((start, None))
    return spans


def episode_contacts(path: Path, trim: tuple[float, float] | None, min_s: float) -> dict[str, Any] | None:
    """One episode's contact record in its kept span, or None for an episode without ground truth."""
    episode = read_episode(path, with_frames=False)
    truth = episode.topics.get("/sim/ground_truth")
    if not truth:
        return None
    t_s = (np.array([g["host_ns"] for g in truth], dtype=np.int64) - int(episode.meta["start_host_ns"])) / 1e9
    keep = np.ones(len(t_s), dtype=bool) if trim is None else (t_s >= trim[0]) & (t_s <= trim[1])
    t_s = t_s[keep]
    contact = np.array([bool(g["contact"]) for g in truth])[keep]
    phase = np.array([int(g["phase"]) for g in truth])[keep]
    if len(t_s) == 0:
        return None
    row: dict[str, Any] = {
        "start_contact": bool(contact[0]),
        "start_phase": int(phase[0]),
        "engaged": bool(contact.any()),
        "losses": 0,
        "regained": 0,
        "no_contact_s": 0.0,
        "after_contact_s": 0.0,
    }
    if not contact.any():
        return row
    end_s = float(t_s[-1])
    row["after_contact_s"] = end_s - float(t_s[int(np.argmax(contact))])
    for start, end in _spans_without(t_s, contact):
        length = (end if end is not None else end_s) - start
        row["no_contact_s"] += length
        if length > min_s:
            row["losses"] += 1
            row["regained"] += end is not None
    return row


def contact_losses(roots: list[Path], min_s: float = 1.0) -> dict[str, Any]:
    """Per-task counts over the finished, kept episodes of the sessions at ``roots``."""
    tasks: dict[str, dict[str, Any]] = {}
    skipped = 0
    for root in roots:
        session = Session.open(Path(root), create=False)
        curation = Curation.load(session.root)
        for entry in session.episodes:
            state = curation.state(entry.index)
            if entry.status not in FINISHED or state.rejected:
                continue
            row = episode_contacts(session.path_of(entry), state.trim, min_s)
            if row is None:
                skipped += 1
                continue
            t = tasks.setdefault(
                entry.task,
                {
                    "episodes": 0,
                    "lose_contact": 0,
                    "losses": 0,
                    "regained": 0,
                    "no_contact_s": 0.0,
                    "after_contact_s": 0.0,
                    "start_without_contact": 0,
                    "start_in_transport": 0,
                },
            )
            t["episodes"] += 1
            t["lose_contact"] += row["losses"] > 0
            for key in ("losses", "regained", "no_contact_s", "after_contact_s"):
                t[key] += row[key]
            if not row["start_contact"]:
                t["start_without_contact"] += 1
                t["start_in_transport"] += row["start_phase"] == TRANSPORT
    for t in tasks.values():
        t["no_contact_share"] = t["no_contact_s"] / t["after_contact_s"] if t["after_contact_s"] else 0.0
        t["no_contact_s"] = round(t["no_contact_s"], 2)
        t["after_contact_s"] = round(t["after_contact_s"], 2)
    return {"min_s": min_s, "tasks": dict(sorted(tasks.items())), "skipped_without_ground_truth": skipped}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("roots", nargs="+", type=Path, help="simulated session folders")
    parser.add_argument("--min-s", type=float, default=1.0, help="shortest loss of contact counted, s")
    parser.add_argument("--json", action="store_true", help="print the counts as JSON")
    args = parser.parse_args()
    out = contact_losses(args.roots, args.min_s)
    if args.json:
        print(json.dumps(out, indent=1))
        return
    print(
        f"{'task':<5}{'episodes':>9}{'lose >' + str(args.min_s) + ' s':>13}{'regained':>10}{'no contact':>12}"
        f"{'start w/o':>11}{'of which in transport':>23}"
    )
    for task, t in out["tasks"].items():
        print(
            f"{task:<5}{t['episodes']:>9}{t['lose_contact']:>13}{t['regained']:>7}/{t['losses']:<2}"
            f"{100 * t['no_contact_share']:>11.1f}%{t['start_without_contact']:>11}{t['start_in_transport']:>23}"
        )
    if out["skipped_without_ground_truth"]:
        print(f"({out['skipped_without_ground_truth']} episodes without ground truth skipped)")


if __name__ == "__main__":
    main()
