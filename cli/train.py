"""``magvla train``: train a Mag-VLA policy on a dataset built by ``magvla build-dataset``."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from cli.errors import UserError, user_errors
from cli.progress import TrainBar
from magvla_data.errors import BadInput
from magvla_model.config import HEADS
from magvla_model.presets import PRESETS, get_preset


@user_errors
def train(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder DS (with DS/train and DS/val).")],
    out: Annotated[Path, typer.Option(help="Run folder RUN (config, metrics.jsonl, loss.png, checkpoints, policy).")],
    preset: Annotated[str, typer.Option(help=f"Preset: {', '.join(PRESETS)}.")] = "cpu",
    head: Annotated[str | None, typer.Option(help=f"Action head: {', '.join(HEADS)} (default: the preset's).")] = None,
    steps: Annotated[int | None, typer.Option(help="Optimiser steps (default: the preset's).")] = None,
    batch_size: Annotated[int | None, typer.Option(help="Effective batch, over processes and accumulation.")] = None,
    micro_batch: Annotated[int | None, typer.Option(help="Samples per process per forward pass.")] = None,
    lr: Annotated[float | None, typer.Option(help="Peak learning rate.")] = None,
    image_size: Annotated[int | None, typer.Option(help="Frame side in pixels (multiple of 28).")] = None,
    model_id: Annotated[str | None, typer.Option(help="Hub id or local path of the backbone's weights.")] = None,
    eval_every: Annotated[int | None, typer.Option(help="Steps between validations.")] = None,
    save_every: Annotated[int | None, typer.Option(help="Steps between checkpoints.")] = None,
    seed: Annotated[
        int | None, typer.Option(help="Seed of sampling, augmentation, dropout and initialisation.")
    ] = None,
    no_augment: Annotated[bool, typer.Option("--no-augment", help="Turn the photometric augmentation off.")] = False,
    motion_token: Annotated[
        bool,
        typer.Option(
            "--motion-token",
            help="Give the action decoder the arms' last state steps as one more token (not in the paper; "
            "docs/results.md).",
        ),
    ] = False,
    motion_token_dropout: Annotated[
        float,
        typer.Option(
            help="With --motion-token: the share of training samples whose motion token is masked out "
            "(0 keeps it always; e.g. 0.5 against the copycat failure, docs/results.md).",
        ),
    ] = 0.0,
    keyframe_weight: Annotated[
        float,
        typer.Option(
            help="How much the sample draw favours keyframes, where copying the arms' last step is wrong "
            "(0 uniform, 1 in proportion to that error; against the copycat failure, docs/training.md).",
        ),
    ] = 0.0,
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
    try:
        chosen = get_preset(preset)
    except BadInput as exc:
        raise UserError(str(exc)) from None
    if head is not None and head not in HEADS:
        raise UserError(f"--head {head!r}: choose one of {', '.join(HEADS)}")
    policy = chosen.policy
    if head is not None:
        policy = replace(policy, head=replace(policy.head, kind=head))
    if motion_token_dropout and not motion_token:
        raise UserError("--motion-token-dropout needs --motion-token")
    if motion_token:
        try:
            policy = replace(policy, motion_token=True, motion_token_dropout=motion_token_dropout)
        except BadInput as exc:
            raise UserError(f"--motion-token-dropout {motion_token_dropout}: {exc}") from None
    bb_changes = {k: v for k, v in {"image_size": image_size, "model_id": model_id}.items() if v is not None}
    if bb_changes:
        policy = replace(policy, backbone=replace(policy.backbone, **bb_changes))  # type: ignore[arg-type]
    train_changes: dict[str, object] = {
        k: v
        for k, v in {
            "steps": steps,
            "batch_size": batch_size,
            "micro_batch": micro_batch,
            "lr": lr,
            "eval_every": eval_every,
            "save_every": save_every,
            "seed": seed,
        }.items()
        if v is not None
    }
    if batch_size is not None and micro_batch is None:
        train_changes["micro_batch"] = min(chosen.train.micro_batch, batch_size)
    if no_augment:
        train_changes["augment"] = None
    if not 0 <= keyframe_weight <= 1:
        raise UserError(f"--keyframe-weight {keyframe_weight}: must be in [0, 1]")
    if keyframe_weight:
        train_changes["keyframe_weight"] = keyframe_weight
    cfg = replace(chosen.train, **train_changes)  # type: ignore[arg-type]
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
            preset=preset,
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
