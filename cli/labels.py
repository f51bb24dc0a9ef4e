"""``magvla label-phases``: automatic approach / transport labels."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from cli.errors import user_errors
from cli.progress import progress_bar
from magvla_data.labels.sessions import label_sessions


@user_errors
def label_phases(
    raw: Annotated[list[Path], typer.Argument(help="Session folders (or episode .mcap files) to label.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON summary on stdout.")] = False,
) -> None:
    """Label every frame approach (0) or transport (1) from the cargo's motion in the video and the arm states.

    Writes episode_NNNNNN.labels.json next to each episode (the recording is never touched). A manual override,
    episode_NNNNNN.labels.override.json with {"ranges": [[first_frame, last_frame, phase], ...]}, takes
    precedence (its frame numbers count the recorded file's frames). Curation decisions are honoured: rejected
    episodes are skipped, trimmed ones labelled over their kept span only (magvla episodes). Episodes that fail
    their integrity check are named and left unlabelled; a session that is being recorded is refused. Episodes
    with low confidence are listed for review. On simulated sessions the summary includes the frame accuracy
    against the simulator's ground truth, overall and per task, and the switch-time error.

    Example: magvla label-phases RAW --json
    """
    console = Console(stderr=True)
    with progress_bar(console) as progress:
        bar = progress.add_task("labelling", total=None)
        summary = label_sessions(
            raw, on_start=lambda n: progress.update(bar, total=n), on_episode=lambda: progress.advance(bar)
        )
    results, damaged, skipped = summary["episodes"], summary["damaged"], summary["skipped"]
    for d in damaged:
        print(f"magvla: warning: {d['file']}: damaged, not labelled: {d['problem']}", file=sys.stderr)
    if as_json:
        print(json.dumps(summary))
        return
    table = Table(title="Phase labels")
    for col in ("episode", "task", "switch (s)", "confidence", "review", "accuracy vs sim", "switch error (s)"):
        table.add_column(col)
    for r in results:
        gt = r.get("ground_truth") or {}
        table.add_row(
            r["episode"],
            r["task"],
            "-" if r["switch_time_s"] is None else f"{r['switch_time_s']:.2f}",
            f"{r['confidence']:.2f}",
            "yes" if r["low_confidence"] else "",
            f"{gt['frame_accuracy']:.3f}" if gt else "",
            str(gt.get("switch_time_error_s", "")),
        )
    out = Console()
    out.print(table)
    if "frame_accuracy" in summary:
        print(
            f"frame accuracy {summary['frame_accuracy']:.4f}; per task {summary['frame_accuracy_per_task']}; "
            f"median switch-time error {summary['switch_time_error_s']['median']} s"
        )
    if summary["low_confidence"]:
        print("review: " + ", ".join(summary["low_confidence"]))
    for d in skipped:
        print(f"skipped: {d['episode']}: {d['reason']}")
