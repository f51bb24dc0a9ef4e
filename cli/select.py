"""``magvla select``: the checkpoint (of one or more runs) to deploy, chosen by closed-loop validation rollouts."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from cli.config_options import config_options
from cli.errors import UserError, user_errors
from cli.progress import progress_bar
from magvla_data.atomic import OutputLock, write_atomic
from magvla_data.contract import RECORD_QUALITY, TASKS
from magvla_model.rollout_config import SelectConfig


@user_errors
@config_options(
    SelectConfig,
    names={"tasks": "task", "max_duration_s": "max_duration", "decay": "ensemble_decay"},
    convert={"jpeg_quality": (int, RECORD_QUALITY, lambda quality: quality or None)},
    help={
        "tasks": f"Task to validate on, repeatable (default: {', '.join(TASKS)}).",
        "first_seed": "Layout seed of the first trial; all must lie in 13000-19999, the selection layouts (not the "
        "evaluation's 10000-12999 nor the corrections' 20000+).",
        "jpeg_quality": "JPEG quality the training sessions were recorded with (0: uncompressed frames).",
    },
)
def select(
    runs: Annotated[
        list[Path],
        typer.Argument(help="Run folders (their checkpoints are the candidates) or saved policy folders."),
    ],
    config: SelectConfig,
    step: Annotated[
        list[int] | None, typer.Option(help="Only the checkpoints at this training step, repeatable (default: all).")
    ] = None,
    jobs: Annotated[int, typer.Option(help="Rollouts run side by side, one process (and one core) each.")] = 1,
    out: Annotated[
        Path | None,
        typer.Option(help="Write the ranking (JSON) here; rollouts so far are kept in OUT.partial, a rerun resumes."),
    ] = None,
    plot: Annotated[Path | None, typer.Option(help="Write a bar chart of transport per candidate (PNG).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the ranking as JSON.")] = False,
) -> None:
    """Closed-loop model selection on the simulated rig: every checkpoint of the runs (RUN/checkpoints/step-*)
    rolled out on validation layouts kept for it (13000-19999), ranked by mean transport success over the tasks,
    then approach success, then speed. Offline validation does not tell policies apart in closed loop
    (docs/results.md); measure the selected one afterwards on the evaluation layouts with magvla rollout.

      magvla select RUN --trials 10 --jobs 2 --out SELECT.json
      magvla select RUN_SEED0 RUN_SEED1 --step 4000 --step 5000 --task C --plot select.png
    """
    from magvla_model.select import candidates

    if plot is not None and plot.suffix.lower() != ".png":
        raise UserError(f"{plot}: --plot writes a PNG (name it .png)")
    if jobs < 1:  # before the candidates are read (select() checks it again, for other callers)
        raise UserError(f"--jobs must be >= 1, got {jobs}")
    cands = candidates(runs, step)  # a SelectError (bad input) is one line, exit 2
    for c in cands:  # a broken candidate is named before any rollout runs
        _check_loads(c.path)
    result = _run(cands, config, jobs, out)
    if plot is not None:
        from magvla_model.tables import selection_chart

        plot.parent.mkdir(parents=True, exist_ok=True)
        selection_chart(result, plot)
    if as_json:
        print(json.dumps(result, indent=1))
        return
    from magvla_model.tables import selection_table

    console = Console(soft_wrap=True, markup=False)  # a table and a path to copy: never wrapped
    console.print(selection_table(result))
    best: dict[str, Any] = result["selected"]
    console.print(f"selected {best['name']}: {best['path']} (next: magvla rollout {best['path']} --task T --trials 20)")


def _run(cands: list[Any], config: SelectConfig, jobs: int, out: Path | None) -> dict[str, Any]:
    """Every candidate's rollouts (resumed from OUT.partial, kept there as they finish), ranked; written to OUT."""
    from magvla_model.select import SelectProgress
    from magvla_model.select import select as run_select

    tasks = config.tasks
    with contextlib.ExitStack() as stack:
        if out is not None:  # one writer: a second selection into OUT is refused, naming this one
            out.parent.mkdir(parents=True, exist_ok=True)
            stack.enter_context(OutputLock(out, "magvla select"))
        progress = SelectProgress(out, config) if out is not None else None
        done = progress.load() if progress is not None else {}
        paths = {str(c.path) for c in cands}
        done = {key: summary for key, summary in done.items() if key[0] in paths}  # others' rollouts stay unused
        console = Console(stderr=True)
        if done and progress is not None:
            console.print(f"resuming: {len(done)} of {len(cands) * len(tasks)} rollouts from {progress.path}")

        def on_rollout(c: Any, t: str, summary: dict[str, Any]) -> None:
            if progress is not None:
                progress.add(c, t, summary)
            bar.advance(job)

        with progress_bar(console) as bar:
            job = bar.add_task(f"select: {len(cands)} candidates x {len(tasks)} tasks", total=len(cands) * len(tasks))
            bar.advance(job, len(done))
            result = run_select(cands, config, jobs, on_rollout=on_rollout, done=done)
        if out is not None and progress is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(out, json.dumps(result, indent=1))
            progress.finish()
    return result


def _check_loads(path: Path) -> None:
    """The candidate's saved policy is whole and its base weights are here (a damaged or foreign folder is one
    line, not a worker's traceback), checked without loading it: a 7B candidate loads once, in its rollouts."""
    from magvla_model.policy import MagVLAPolicy

    try:
        MagVLAPolicy.check_saved(path)
    except Exception as exc:  # noqa: BLE001 - any damage is named, with its cause, as one line
        raise UserError(f"{path}: cannot load the policy ({exc})") from None
