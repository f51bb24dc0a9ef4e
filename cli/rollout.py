"""``magvla replay`` (open loop on a recorded episode) and ``magvla rollout`` (closed loop)."""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import Progress

from cli.errors import UserError, user_errors


def _load(run: Path):  # type: ignore[no-untyped-def]
    from magvla_model.evaluate import policy_dir
    from magvla_model.policy import MagVLAPolicy

    try:
        return MagVLAPolicy.from_pretrained(policy_dir(run))
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None


@user_errors
def replay(
    run: Annotated[Path, typer.Argument(help="Run folder (or saved policy folder).")],
    dataset: Annotated[Path, typer.Option(help="Dataset split, e.g. DS/test.")],
    episode: Annotated[int, typer.Option(help="Episode index in the split.")] = 0,
    save: Annotated[Path | None, typer.Option(help="Write a Rerun recording (.rrd) of predictions vs data.")] = None,
    plot: Annotated[Path | None, typer.Option(help="Write the phase timeline as a PNG.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the episode's metrics as JSON.")] = False,
) -> None:
    """Open-loop replay: the policy predicts a chunk at every step of a recorded episode; per-episode metrics,
    and a Rerun view overlaying predicted and recorded trajectories.

      magvla replay RUN --dataset DS/test --episode 0 --save replay0.rrd
    """
    from magvla_model.data import DataError, SplitData
    from magvla_model.replay import phase_timeline_plot, save_rerun
    from magvla_model.replay import replay as run_replay

    if save is not None and save.suffix != ".rrd":
        raise UserError(f"{save}: Rerun recordings end in .rrd")
    policy = _load(run)
    try:
        data = SplitData.for_policy(dataset, policy.config)
    except DataError as exc:
        raise UserError(str(exc)) from None
    pred, metrics = run_replay(policy, data, episode)
    if save is not None:
        save_rerun(pred, data, save)
    if plot is not None:
        phase_timeline_plot(pred, plot, f"episode {episode} ({metrics['task']})")
    if as_json:
        print(json.dumps(metrics, indent=1))
        return
    c = Console()
    c.print(
        f"episode {episode} ({metrics['samples']} steps, task {metrics['task']}): RMSE {metrics['rmse_overall']:.2f} "
        f"ticks, endpoint {metrics['endpoint_mean']:.2f}, direction {100 * metrics['direction_accuracy']:.1f}%, "
        f"phase {100 * metrics['phase_accuracy_overall']:.1f}%"
    )
    if save is not None:
        c.print(f"{save}: open it with: rerun {save}")


class Backend(StrEnum):
    sim = "sim"
    hardware = "hardware"


@user_errors
def rollout(
    run: Annotated[Path, typer.Argument(help="Run folder (or saved policy folder).")],
    backend: Annotated[Backend, typer.Option(help="sim: the simulated rig; hardware: the lab rig.")] = Backend.sim,
    task: Annotated[str, typer.Option(help="Task: A, B or C.")] = "A",
    trials: Annotated[int, typer.Option(help="Trials (sim: unseen layouts, seeds from --first-seed).")] = 20,
    first_seed: Annotated[int, typer.Option(help="Layout seed of the first trial.")] = 10_000,
    max_duration: Annotated[float, typer.Option(help="Longest trial, s.")] = 60.0,
    no_ensemble: Annotated[bool, typer.Option("--no-ensemble", help="Execute each chunk's first action only.")] = False,
    videos: Annotated[Path | None, typer.Option(help="Folder for one MP4 per trial.")] = None,
    out: Annotated[Path | None, typer.Option(help="Write the results (JSON) here.")] = None,
    config: Annotated[Path | None, typer.Option(help="Rig config (YAML/TOML), for --backend hardware.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the results as JSON.")] = False,
) -> None:
    """Closed-loop control at 10 Hz: 4-frame history through the frame-feature cache, temporal ensembling
    (lambda 0.01), and every action through the rig's workspace and speed limits. Reports approach and transport
    success rates (simulator ground truth).

      magvla rollout RUN --backend sim --task B --trials 20 --json
    """
    from magvla_model.rollout import RolloutConfig
    from magvla_model.rollout import rollout as run_rollout

    if task not in ("A", "B", "C"):
        raise UserError(f"--task {task!r}: choose A, B or C")
    policy = _load(run)
    if backend is Backend.hardware:
        from cli.rollout_hardware import rollout_hardware

        rollout_hardware(policy, config, task, max_duration, not no_ensemble)
        return
    cfg = RolloutConfig(
        task=task, trials=trials, first_seed=first_seed, max_duration_s=max_duration, ensemble=not no_ensemble
    )
    console = Console(stderr=True)
    with Progress(console=console, disable=not console.is_terminal, transient=True) as bar:
        job = bar.add_task(f"rollout task {task}", total=trials)
        summary = run_rollout(policy, cfg, videos, on_trial=lambda _t: bar.advance(job))
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(summary, indent=1))
    if as_json:
        print(json.dumps(summary, indent=1))
        return
    Console().print(
        f"task {task}, {trials} trials: approach {100 * summary['approach_success_rate']:.0f}%, "
        f"transport {100 * summary['transport_success_rate']:.0f}%"
    )
