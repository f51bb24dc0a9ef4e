"""``magvla build-dataset``: raw sessions -> LeRobot v3 train / val / test datasets."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from cli.config_options import config_options
from cli.errors import user_errors
from cli.progress import progress_bar
from magvla_data.dataset.build import BuildConfig, build_dataset
from magvla_data.dataset.split import parse_ratio


@user_errors
@config_options(
    BuildConfig,
    names={"ratio": "split", "select": "episodes"},
    convert={"ratio": (str, "60:9:6", parse_ratio)},
    skip=("fps", "tolerance_s"),  # the paper's 10 Hz grid and its frame tolerance
)
def build(
    raw: Annotated[list[Path], typer.Argument(help="Labelled session folders.")],
    out: Annotated[Path, typer.Option(help="Output folder; gets train/, val/, test/, split.json, README.md.")],
    config: BuildConfig,
    as_json: Annotated[bool, typer.Option("--json", help="Print the build summary as JSON.")] = False,
) -> None:
    """Resample labelled sessions to 10 Hz and write LeRobot v3 datasets split by episode (60:9:6 by default).

    State is both manipulators' planar position in ticks at each frame's capture time, action the next state minus
    this one, phase the label, the task string the episode's prompt (one of 70), and capture_time_s the real
    capture time. The output appears only when complete; bad input is reported before anything is written.

    Curation decisions (magvla episodes reject / trim) are honoured; README.md and split.json list every episode
    left out and why (rejected, excluded, not selected, status, damaged, duplicate).

    Example: magvla build-dataset RAW --out DS --split 60:9:6 --seed 0
             magvla build-dataset RAW RAW2 --out DS2      (RAW2: corrections, which go to train)
    """
    console = Console(stderr=True)
    with progress_bar(console, "[bold]building[/]", "{task.completed}/{task.total} frames", remaining=True) as bar:
        task = bar.add_task("build", total=None)
        summary = build_dataset(
            raw, out, config, on_progress=lambda done, total: bar.update(task, completed=done, total=total)
        )
    if as_json:
        print(json.dumps(summary))
        return
    e, f = summary["episodes"], summary["frames"]
    print(
        f"{out}: train {e['train']} episodes / {f['train']} frames, val {e['val']} / {f['val']}, "
        f"test {e['test']} / {f['test']} ({summary['vcodec']}, {summary['fps']} Hz)"
    )
    for note in summary["notes"]:
        print(f"note: {note}")
    for d in summary["left_out"]:
        print(f"left out: {d['episode']}: {d['reason']}")
