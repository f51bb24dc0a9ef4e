"""``magvla build-dataset``: raw sessions -> LeRobot v3 train / val / test datasets."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from cli.errors import user_errors
from cli.progress import progress_bar
from magvla_data.dataset.build import BuildConfig, build_dataset
from magvla_data.dataset.split import parse_ratio


@user_errors
def build(
    raw: Annotated[list[Path], typer.Argument(help="Labelled session folders.")],
    out: Annotated[Path, typer.Option(help="Output folder; gets train/, val/, test/, split.json, README.md.")],
    split: Annotated[
        str,
        typer.Option(
            help="A ratio, not counts: train:val:test share of the episodes (60:9:6 gives 60/9/6 of 75). Val and "
            "test get their rounded share and at least one episode each, so small sessions round: 4 episodes give "
            "2/1/1 at 60:9:6, 3:1:1 or 2:1:1. The summary prints the counts."
        ),
    ] = "60:9:6",
    seed: Annotated[int, typer.Option(help="Seed of the split and of the prompt assignment.")] = 0,
    vcodec: Annotated[
        str,
        typer.Option(help="Video codec: libsvtav1 (default: smallest files at the same quality), h264, hevc."),
    ] = "libsvtav1",
    gop: Annotated[
        int,
        typer.Option(
            help="Key-frame interval, frames (LeRobot's default is 2; 10 encodes twice as fast at a third of the size, "
            "for a slower random seek: docs/benchmarks.md)."
        ),
    ] = 10,
    holdout_prompts: Annotated[int, typer.Option(help="Prompt variants per task kept out of training.")] = 0,
    allow_gaps: Annotated[
        bool, typer.Option(help="Bridge video gaps with the nearest frame instead of refusing.")
    ] = False,
    include_recovered: Annotated[bool, typer.Option(help="Also use episodes recovered after a crash.")] = False,
    include_timeout: Annotated[
        bool, typer.Option(help="Also use episodes that --max-duration ended before success (status timeout).")
    ] = False,
    skip_damaged: Annotated[
        bool,
        typer.Option(
            help="Leave out episodes that fail their integrity check (listed in the summary) instead of refusing."
        ),
    ] = False,
    episodes: Annotated[
        list[str] | None,
        typer.Option(
            "--episodes",
            help="Only these episodes of a session: SESSION:RANGES, e.g. RAW:0-3,7 (repeat for more sessions; "
            "sessions not named give all their episodes).",
        ),
    ] = None,
    exclude: Annotated[
        list[str] | None, typer.Option(help="Leave these episodes out: SESSION:RANGES, e.g. RAW:5 (repeatable).")
    ] = None,
    duplicates: Annotated[
        str,
        typer.Option(
            help="Episodes holding the same recording: refuse (default), drop (keep the first), keep (all, in "
            "the first one's split)."
        ),
    ] = "refuse",
    train_only: Annotated[
        list[str] | None,
        typer.Option(
            "--train-only",
            help="A session whose episodes all go to train, outside the split (e.g. extra demonstrations that must "
            "leave val and test as they were; repeatable). Intervention episodes (rollout --corrections) always do.",
        ),
    ] = None,
    history_s: Annotated[
        float,
        typer.Option(
            help="Of a trimmed episode (an intervention's takeover, a curation trim), keep this many seconds before "
            "the kept span as history-only rows (history_only = 1): the first samples' frame and state history "
            "as it was, not padded; never samples. 0 pads instead.",
        ),
    ] = 0.5,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing output folder.")] = False,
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
    config = BuildConfig(
        ratio=parse_ratio(split),
        seed=seed,
        vcodec=vcodec,
        gop=gop,
        holdout_prompts=holdout_prompts,
        allow_gaps=allow_gaps,
        include_recovered=include_recovered,
        include_timeout=include_timeout,
        skip_damaged=skip_damaged,
        overwrite=overwrite,
        select=tuple(episodes or ()),
        exclude=tuple(exclude or ()),
        duplicates=duplicates,
        train_only=tuple(train_only or ()),
        history_s=history_s,
    )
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
