"""``magvla replay`` (open loop on a recorded episode) and ``magvla rollout`` (closed loop)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from cli.config_options import config_options
from cli.errors import UserError, user_errors
from cli.progress import progress_bar
from magvla_data.contract import RECORD_QUALITY, TASK_HELP
from magvla_data.record.corrections import CorrectionConfig
from magvla_model.rollout_config import FIRST_ROLLOUT_SEED, Execution, RolloutConfig


def _load(run: Path):  # type: ignore[no-untyped-def]
    from magvla_model.evaluate import policy_dir
    from magvla_model.policy import MagVLAPolicy

    try:
        return MagVLAPolicy.from_pretrained(policy_dir(run))
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None


def _load_all(runs: list[Path]) -> list[Any]:
    """Each run's policy; several must agree on what they see and predict (a seed ensemble)."""
    from magvla_model.runtime import ensemble_mismatch

    policies = [_load(r) for r in runs]
    if (mismatch := ensemble_mismatch(policies)) is not None:
        raise UserError(f"{' '.join(map(str, runs))}: {mismatch}")
    return policies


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
@config_options(
    RolloutConfig,
    param="rollout_config",
    names={
        "max_duration_s": "max_duration",
        "hold_s": "hold",
        "decay": "ensemble_decay",
        "state_envelope_ticks": "state_envelope",
    },
    convert={"jpeg_quality": (int, RECORD_QUALITY, lambda quality: quality or None)},
    help={
        "task": TASK_HELP,
        "trials": "Trials (sim: unseen layouts, seeds from --first-seed).",
        "jpeg_quality": "JPEG quality the training sessions were recorded with: every frame goes "
        "through it before the policy sees it, as recorded frames did (0: uncompressed frames).",
    },
    skip=("first_seed", "control_hz"),  # first_seed's default follows --corrections; the dataset's 10 Hz
)
@config_options(
    CorrectionConfig,
    param="correction_config",
    names={"out": "corrections", "lead_in_s": "lead_in", "stall_s": "stall", "operator_max_s": "takeover_max"},
    skip=("progress_um", "state_z", "clipped_steps", "min_policy_s", "style", "hold_s"),
)  # fmt: skip
def rollout(
    runs: Annotated[
        list[Path],
        typer.Argument(
            help="Run folder (or saved policy folder). Several: a seed ensemble, every step the mean of their chunks."
        ),
    ],
    rollout_config: RolloutConfig,
    correction_config: CorrectionConfig,
    backend: Annotated[Backend, typer.Option(help="sim: the simulated rig; hardware: the lab rig.")] = Backend.sim,
    first_seed: Annotated[
        int | None,
        typer.Option(
            help="Layout seed of the first trial (default 10000, the unseen evaluation layouts; with --corrections "
            "20000, so that corrections never come from the layouts evaluations use)."
        ),
    ] = None,
    no_ensemble: Annotated[
        bool, typer.Option("--no-ensemble", help="Same as --execution newest: the newest chunk's action only.")
    ] = False,
    videos: Annotated[Path | None, typer.Option(help="Folder for one MP4 per trial.")] = None,
    out: Annotated[Path | None, typer.Option(help="Write the results (JSON) here.")] = None,
    config: Annotated[Path | None, typer.Option(help="Rig config (YAML/TOML), for --backend hardware.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the results as JSON.")] = False,
) -> None:
    """Closed-loop control at 10 Hz: each frame through the recorders' JPEG and the loader's resize (the pixels
    the policy was trained on), 4-frame history through the frame-feature cache, temporal ensembling (lambda
    0.01, --ensemble-decay), and every action through the rig's workspace and speed limits. Reports approach and
    transport success rates (simulator ground truth), the simulated latency and the measured inference time per
    step.

      magvla rollout RUN --backend sim --task B --trials 20 --json
      magvla rollout RUN --backend sim --task B --latency-ms 100 --execution chunk
      magvla rollout RUN --backend sim --task C --trials 20 --corrections RAW2
      magvla rollout RUN_SEED0 RUN_SEED1 RUN_SEED2 --backend sim --task C    # a seed ensemble
    """
    cfg = _with_cli_choices(rollout_config, no_ensemble, first_seed, correction_config.out)
    name = " + ".join(map(str, runs))  # the policy in control, recorded with each takeover
    if backend is Backend.hardware:
        if cfg.latency_ms:
            raise UserError("--latency-ms simulates latency on --backend sim; on the rig the latency is real")
        from cli.rollout_hardware import rollout_hardware

        # the policies load once the rig is open: a missing device is named before a model loads
        rollout_hardware(lambda: _load_all(runs), config, cfg, correction_config, policy_name=name)
        return
    takeovers = correction_config if correction_config.out is not None else None
    summary = _rollout_sim(runs, name, cfg, takeovers, videos)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(summary, indent=1))
    if as_json:
        print(json.dumps(summary, indent=1))
    else:
        _print_summary(summary, cfg, correction_config.out)


def _with_cli_choices(
    cfg: RolloutConfig, no_ensemble: bool, first_seed: int | None, corrections: Path | None
) -> RolloutConfig:
    """``cfg`` with --no-ensemble and --first-seed applied: --first-seed's default follows --corrections, and
    corrections never come from the evaluation's layouts."""
    from magvla_data.record.corrections import FIRST_CORRECTION_SEED

    if no_ensemble and cfg.execution is Execution.chunk:
        raise UserError("--no-ensemble and --execution chunk contradict each other: give one")
    if first_seed is None:
        first_seed = FIRST_CORRECTION_SEED if corrections is not None else FIRST_ROLLOUT_SEED
    elif corrections is not None and FIRST_ROLLOUT_SEED - cfg.trials < first_seed < FIRST_CORRECTION_SEED:
        raise UserError(
            f"--corrections with --first-seed {first_seed}: layouts {FIRST_ROLLOUT_SEED}-{FIRST_CORRECTION_SEED - 1} "
            "are the evaluation's; corrections recorded there would train on them (use --first-seed "
            f"{FIRST_CORRECTION_SEED} or above)"
        )
    execution = Execution.newest if no_ensemble else cfg.execution
    return dataclasses.replace(cfg, first_seed=first_seed, execution=execution)  # checked again: --first-seed


def _rollout_sim(
    runs: list[Path], name: str, cfg: RolloutConfig, correction_cfg: Any, videos: Path | None
) -> dict[str, Any]:
    """The trials on the simulated rig (with takeovers recorded into ``correction_cfg.out``, naming the policy
    ``name``): the summary."""
    import numpy as np

    from magvla_data.record.corrections import CorrectionRecorder
    from magvla_data.record.session import SessionBusyError, SessionError
    from magvla_model.rollout import rollout as run_rollout

    policies = _load_all(runs)
    policy = policies[0]
    if cfg.state_envelope_ticks is not None:
        from magvla_model.runtime import state_envelope

        state_envelope(policy.stats, cfg.state_envelope_ticks, f"{runs[0]}")  # the policy has a state range
    with contextlib.ExitStack() as stack:
        recorder = None
        if correction_cfg is not None:
            try:
                mean, std = np.asarray(policy.stats.state_mean), np.asarray(policy.stats.state_std)
                recorder = stack.enter_context(CorrectionRecorder(correction_cfg, name, mean, std))
            except (SessionError, SessionBusyError) as exc:
                raise UserError(str(exc)) from None
        bar = stack.enter_context(progress_bar(Console(stderr=True)))
        job = bar.add_task(f"rollout task {cfg.task}", total=cfg.trials)
        summary = run_rollout(policies, cfg, videos, on_trial=lambda _t: bar.advance(job), corrections=recorder)
    summary["runs"] = [str(r) for r in runs]
    return summary


def _print_summary(summary: dict[str, Any], cfg: RolloutConfig, corrections: Path | None) -> None:
    timing = summary["inference_ms"]
    console = Console()
    console.print(
        f"task {cfg.task}, {cfg.trials} trials: approach {100 * summary['approach_success_rate']:.0f}%, "
        f"transport {100 * summary['transport_success_rate']:.0f}% (latency {cfg.latency_ms:g} ms; inference "
        f"{timing.get('p50', float('nan')):.1f} ms p50 over {timing['count']} steps)"
    )
    failed = {kind.replace("_", " "): n for kind, n in summary["failures"].items() if n}
    if failed:
        console.print("failures: " + ", ".join(f"{n} {kind}" for kind, n in failed.items()))
    if corrections is not None:
        done = sum(bool(r["operator_success"]) for r in summary["results"] if r["takeover_s"] is not None)
        console.print(
            f"{summary['takeovers']} takeover(s), {done} finished by the operator, recorded in {corrections} "
            f"(next: magvla label-phases {corrections})"
        )
