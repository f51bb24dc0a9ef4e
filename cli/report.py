"""``magvla report``: a QA report of sessions, markdown plus PNG strips, flagged episodes first."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from cli.errors import user_errors
from cli.progress import progress_bar
from magvla_data.report import write_report


@user_errors
def report(
    raw: Annotated[list[Path], typer.Argument(help="Session folders (simulated or hardware).")],
    out: Annotated[Path, typer.Option(help="Report folder: README.md, report.json, episodes/*.png.")],
    overwrite: Annotated[bool, typer.Option(help="Replace an earlier report in OUT.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report's summary as JSON.")] = False,
) -> None:
    """Write a session QA report: a table of every episode, then per episode a strip with its first frame and
    both arms' paths, the phase timeline (labels, and the simulator's phases where recorded) and the speed
    profile. Flagged episodes come first (damaged, rejected, aborted, recovered, timeout, low label
    confidence, missing or stale labels, dropped frames, camera stalls, duplicates, interventions).

    Example: magvla report RAW --out QA
    """
    console = Console(stderr=True)
    with progress_bar(console) as progress:
        bar = progress.add_task("report", total=None)
        summary = write_report(raw, out, overwrite=overwrite, on_episode=lambda: progress.advance(bar))
    if as_json:
        print(json.dumps(summary))
        return
    print(f"{out / 'README.md'}: {summary['episodes']} episodes, {len(summary['flagged'])} flagged")
    for key in summary["flagged"]:
        print(f"flagged: {key}")
