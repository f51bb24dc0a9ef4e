"""``magvla evaluate``: the paper's offline metrics of one or more runs on a dataset split."""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from cli.errors import user_errors
from cli.progress import progress_bar


def _set_total(bar: Any, task: Any, total: int) -> None:
    bar.update(task, total=total)


def evaluate_runs(
    runs: list[Path], dataset: Path, names: list[str] | None = None, progress: bool = True
) -> dict[str, dict[str, Any]]:
    """Each run's metrics on the split, by column name, with a progress bar per run."""
    from magvla_model.evaluate import evaluate_run, run_names

    results: dict[str, dict[str, Any]] = {}
    for run, label in zip(runs, run_names(runs, names), strict=True):
        with progress_bar(Console(stderr=True), enabled=progress) as bar:
            task = bar.add_task(f"evaluate {label}", total=None)
            results[label] = evaluate_run(
                run, dataset, on_start=partial(_set_total, bar, task), on_batch=partial(bar.advance, task)
            )
    return results


@user_errors
def evaluate(
    runs: Annotated[list[Path], typer.Argument(help="Run folders (or saved policy folders), one or more.")],
    dataset: Annotated[Path, typer.Option(help="The split to evaluate on, e.g. DS/test.")],
    out: Annotated[Path | None, typer.Option(help="Folder for metrics.json, table.md, direction.png.")] = None,
    name: Annotated[list[str] | None, typer.Option(help="Column name per run (default: the folder names).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the metrics as JSON.")] = False,
) -> None:
    """Every metric of the paper on a held-out split: RMSE overall / approach / transport and per axis (ticks,
    de-normalised), endpoint error mean / median (last chunk step), direction accuracy and mean cosine (moving
    steps: ||true action|| >= 5 ticks per step), phase accuracy overall / approach / transport. Several runs give
    a side-by-side table in the layout of the paper's Tables I / II and a direction bar chart.

      magvla evaluate RUN --dataset DS/test
      magvla evaluate RUN_act RUN_flow --dataset DS/test --out EVAL --json
    """
    from magvla_model.tables import markdown_table, write_evaluation

    results = evaluate_runs(runs, dataset, name)
    written = write_evaluation(results, out) if out is not None else []
    if as_json:
        print(json.dumps(results if len(results) > 1 else next(iter(results.values())), indent=1))
        return
    console = Console()
    console.print(markdown_table(results))
    if written:
        console.print(f"wrote {', '.join(map(str, written))}")
