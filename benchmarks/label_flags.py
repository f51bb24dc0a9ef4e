"""Do the labeller's low-confidence flags mean something? Flags on simulated sessions whose labels are right, and
on the same episodes with a camera stall made on purpose.

    python benchmarks/label_flags.py [--tasks ABC] [--episodes 4] [--seed 7] [--fault-s 1.5] [--groups G,...] [--json]

For each task, ``--episodes`` episodes (seeds ``--seed``, ``--seed`` + 1, ...) are recorded five ways:
- ``clean``: as recorded;
- ``stall_far``: a camera stall of ``--fault-s`` at 1 s, far from the approach/transport switch;
- ``stall_at_switch``: the same stall from 0.5 s before the simulator's switch (read from the clean episode);
- ``occlusion_far`` / ``occlusion_at_switch``: the cargo hidden in the frames (the recorder's ``occlusion``
  fault: debris or a bubble over it) for ``--fault-s``, at the same two times;
- ``drift_before``: a late engagement: the cargo carried 250 um along the channel (the recorder's
  ``cargo_drift``, 1 s) from 2 s before the clean episode's switch, so that it moved before the robot engaged it;
- ``stick_at_switch``: a cargo that slips: held where it is (``cargo_stick``) for ``--fault-s`` from the clean
  episode's switch on, the robot slipping against it.
Each is labelled as ``magvla label-phases`` labels it and compared with the simulator's phases: an episode is
wrong when its switch is off by more than 0.5 s. Reported per group: episodes, wrong ones, and how many of the
right and of the wrong ones are flagged.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

from magvla_data.labels import label_file
from magvla_data.record.session import Session
from magvla_data.record.sim_recorder import FaultPlan, SimRecordConfig, record_sim_session

WRONG_S = 0.5  # a switch off by more than this: labels wrong
FAULTS = {"stall": "camera_stall", "occlusion": "occlusion"}
# the cargo faults: (group, recorder fault, start relative to the clean switch s, duration s or None: --fault-s)
CARGO_FAULTS = [("drift_before", "cargo_drift", -2.0, 1.0), ("stick_at_switch", "cargo_stick", -0.05, None)]


def _label(session_dir: Path) -> list[dict[str, Any]]:
    session = Session.open(session_dir)
    rows = []
    for entry in session.episodes:
        labels = label_file(session.path_of(entry))
        gt = labels.ground_truth or {}
        error = gt.get("switch_time_error_s")
        rows.append(
            {
                "seed": entry.seed,
                "flagged": bool(labels.low_confidence),
                "confidence": labels.confidence,
                "switch_error_s": error,
                "wrong": error is None or abs(error) > WRONG_S,
                "gt_switch_s": gt.get("switch_time_s"),
            }
        )
    return rows


def _summary(rows: list[dict[str, Any]]) -> dict[str, int]:
    right = [r for r in rows if not r["wrong"]]
    wrong = [r for r in rows if r["wrong"]]
    return {
        "episodes": len(rows),
        "wrong": len(wrong),
        "right_flagged": sum(r["flagged"] for r in right),
        "wrong_flagged": sum(r["flagged"] for r in wrong),
    }


PLACES = ("far", "at_switch")  # a camera fault at 1 s, or from 0.5 s before the clean episode's switch
GROUPS = (*(f"{kind}_{where}" for kind in FAULTS for where in PLACES), *(group for group, *_ in CARGO_FAULTS))


def run(
    tasks: str, episodes: int, seed: int, fault_s: float, max_duration_s: float, only: tuple[str, ...] = GROUPS
) -> dict[str, Any]:
    """The clean episodes and the fault groups in ``only`` (``GROUPS``), each summarised (``_summary``)."""
    root = Path(tempfile.mkdtemp(prefix="magvla-flags-"))
    made = [
        (
            f"{kind}_{where}",
            FAULTS[kind],
            lambda sw, where=where: 1.0 if where == "far" else max(sw - 0.5, 0.0),
            fault_s,
        )
        for kind in FAULTS
        for where in PLACES
    ]
    made += [
        (group, kind, lambda sw, shift=shift: max(sw + shift, 0.0), fault_s if s is None else s)
        for group, kind, shift, s in CARGO_FAULTS
    ]
    made = [m for m in made if m[0] in only]
    groups: dict[str, list[dict[str, Any]]] = {"clean": []} | {name: [] for name, *_ in made}
    try:
        for task in tasks:
            base = dict(task=task, jpeg_quality=85, max_duration_s=max_duration_s)
            clean = root / f"clean_{task}"
            record_sim_session(clean, SimRecordConfig(episodes=episodes, seed=seed, **base))  # type: ignore[arg-type]
            rows = _label(clean)
            groups["clean"] += rows
            for k, row in enumerate(rows):
                for group, kind, at, duration_s in made:
                    fault = FaultPlan(kind, episode=0, at_s=at(row["gt_switch_s"] or 1.5), duration_s=duration_s)
                    out = root / f"{group}_{task}{k}"
                    cfg = SimRecordConfig(episodes=1, seed=seed + k, faults=(fault,), **base)  # type: ignore[arg-type]
                    record_sim_session(out, cfg)
                    groups[group] += _label(out)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return {group: _summary(rows) for group, rows in groups.items()} | {
        "all": _summary([r for rows in groups.values() for r in rows])
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="ABC", help="the tasks to record")
    parser.add_argument("--episodes", type=int, default=4, help="episodes a task (seeds --seed, --seed + 1, ...)")
    parser.add_argument("--seed", type=int, default=7, help="the first episode's seed")
    parser.add_argument("--fault-s", type=float, default=1.5, help="how long a stall, occlusion or stick lasts, s")
    parser.add_argument("--max-duration", type=float, default=60.0, help="longest episode, s")
    parser.add_argument(
        "--groups", default=",".join(GROUPS), help="the fault groups to record beside the clean one, comma-separated"
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args()
    groups = tuple(g for g in args.groups.split(",") if g)
    unknown = sorted(set(groups) - set(GROUPS))
    if unknown:
        parser.error(f"--groups: unknown {', '.join(unknown)} (known: {', '.join(GROUPS)})")
    result = run(args.tasks, args.episodes, args.seed, args.fault_s, args.max_duration, groups)
    if args.json:
        print(json.dumps(result))
        return
    print(f"{'group':<18}{'episodes':>9}{'wrong':>7}{'right flagged':>15}{'wrong flagged':>15}")
    for group, s in result.items():
        print(f"{group:<18}{s['episodes']:>9}{s['wrong']:>7}{s['right_flagged']:>15}{s['wrong_flagged']:>15}")


if __name__ == "__main__":
    main()
