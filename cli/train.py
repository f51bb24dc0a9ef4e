"""``magvla train``: train a Mag-VLA policy on a dataset built by ``magvla build-dataset``."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from cli.config_options import config_options
from cli.errors import UserError, user_errors
from cli.progress import TrainBar
from magvla_model.presets import PRESETS, TrainOptions


@user_errors
@config_options(TrainOptions, param="options", help={"preset": f"Preset: {', '.join(PRESETS)}."})
def train(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder DS (with DS/train and DS/val).")],
    out: Annotated[Path, typer.Option(help="Run folder RUN (config, metrics.jsonl, loss.png, checkpoints, policy).")],
    options: TrainOptions,
    resume: Annotated[bool, typer.Option(help="Continue RUN from its latest checkpoint.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Train the policy: the preset gives backbone, head and optimisation; options override single fields.
    Normalisation comes from the train split only; validation on DS/val runs during training. The resolved
    configuration is saved in RUN/config.json.

    Runs on one process, or many with accelerate / torchrun (DDP; gradient accumulation keeps the effective batch):

      magvla train DS --out RUN --preset cpu
      magvla train DS --out RUN --preset cpu --head flow --steps 200
      accelerate launch --num_processes 4 -m cli.main train DS --out RUN --preset magvla-7b
    """
    policy, cfg = options.resolve()
    from magvla_model.data import DataError
    from magvla_model.train import TrainError
    from magvla_model.train import train as run_training

    console = Console(stderr=True)
    try:
        result, _ = run_training(
            dataset,
            out,
            policy,
            cfg,
            preset=options.preset,
            resume=resume,
            callback=TrainBar(console, log_validation=not as_json),
        )
    except (DataError, TrainError) as exc:
        raise UserError(str(exc)) from None
    if int(os.environ.get("RANK", "0")) != 0:  # under torchrun / accelerate: the main process reports
        return
    if as_json:
        print(json.dumps(result.to_dict(), indent=1))
        return
    v = result.val
    console.print(
        f"{out}: {result.steps} steps ({result.processes} process(es), accumulation {result.accumulation}); "
        f"val RMSE {v.get('rmse_overall', float('nan')):.2f} ticks, direction accuracy "
        f"{100 * v.get('direction_accuracy', float('nan')):.1f}%, phase accuracy "
        f"{100 * v.get('phase_accuracy_overall', float('nan')):.1f}%"
    )
    console.print(f"  policy: {out / 'policy'}   metrics: {out / 'metrics.jsonl'}   loss curve: {out / 'loss.png'}")
