"""``magvla sim``: the simulated magnetic rig."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from cli.errors import UserError, user_errors
from cli.progress import progress_bar
from magvla_data.contract import TASK_HELP, task_error
from magvla_data.sim.operator import STYLES
from magvla_data.sim.preview import run_preview

app = typer.Typer(
    help="The simulated rig: phantom, microrobot, magnets, devices and a scripted operator.",
    no_args_is_help=True,
)


@app.command()
@user_errors
def preview(
    task: Annotated[str, typer.Option(help=TASK_HELP)] = "A",
    seed: Annotated[int, typer.Option(help="Seed of the start layout and of the operator.")] = 0,
    out: Annotated[Path, typer.Option(help="Where to write the microscope video (.mp4).")] = Path("preview.mp4"),
    style: Annotated[
        str | None,
        typer.Option(help=f"Operator style ({', '.join(STYLES)}); drawn from the seed if omitted."),
    ] = None,
    max_duration: Annotated[float, typer.Option(help="Give up after this many simulated seconds.")] = 60.0,
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON summary on stdout.")] = False,
) -> None:
    """Run one episode with the scripted operator and write the microscope video.

    The operator approaches the cargo with the two magnets and pushes it along the channel into the goal region.
    The summary gives approach / transport success, their times (s) and the episode length.

    Example: magvla sim preview --task B --seed 3 --out preview.mp4 --json
    """
    if (why := task_error(task)) is not None:
        raise UserError(f"--task {why}")
    if out.suffix.lower() != ".mp4":
        raise UserError(f"{out}: the preview is an MP4 video; give a path ending in .mp4")
    if not out.parent.exists():
        raise UserError(f"{out.parent}: directory does not exist")
    console = Console(stderr=True)
    title, counter = (
        "[bold]sim preview[/] task {task.fields[task]}",
        "{task.completed:.1f}/{task.total:.0f} s simulated",
    )
    with progress_bar(console, title, counter, elapsed=True) as progress:
        bar = progress.add_task("sim", total=max_duration, task=task)
        summary = run_preview(
            task,
            seed,
            out,
            style=style,
            max_duration_s=max_duration,
            on_progress=lambda t: progress.update(bar, completed=t),
        )
    result = summary.to_dict() | {"video": str(out)}
    if as_json:
        print(json.dumps(result))
        return
    table = Table(title=f"Simulated episode, task {task}, seed {seed}")
    table.add_column("field")
    table.add_column("value")
    for key, value in result.items():
        table.add_row(key, f"{value:.2f}" if isinstance(value, float) else str(value))
    Console().print(table)
