"""``magvla demo``: the whole pipeline on the simulated rig, stage by stage, and a report.

    record (A, B, C) ──► label-phases ──► build-dataset ──► train (cpu preset) ──► evaluate (DS/test)
      ──► replay (a test episode: .rrd + phase timeline) ──► rollout (A, B, C) ──► OUT/report.md

Each stage calls the library function behind its command, with the settings the command line it prints would
give, so the user can rerun any stage by hand; the numbers go into the report, progress bars to stderr.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from cli.errors import UserError, user_errors
from magvla_data.contract import TASKS
from magvla_data.errors import BadInput


class Stages:
    """Runs the demo's stages, timing them; a failing stage stops the demo with its message."""

    def __init__(self, console: Console) -> None:
        self.console = console
        self.timings: list[tuple[str, float]] = []

    def run(self, title: str, command: list[str], stage: Callable[[], Any]) -> Any:
        """Run ``stage`` (the library call behind ``magvla COMMAND``), printing the command first."""
        self.console.print(f"[bold]{title}[/]  magvla {' '.join(command)}")
        start = time.perf_counter()
        try:
            result = stage()
        except BadInput as exc:
            raise UserError(f"demo stage '{title}' failed (magvla {' '.join(command)}): {exc}") from None
        self.timings.append((title, time.perf_counter() - start))
        return result


def _pct(x: float | None) -> str:
    return "n/a" if x is None or x != x else f"{100 * x:.0f}%"


def write_report(out: Path, facts: dict[str, Any], timings: list[tuple[str, float]]) -> Path:
    from magvla_model.tables import markdown_table

    rec, labels, ds, tr, ev, rep, roll = (
        facts[k] for k in ("record", "labels", "dataset", "train", "eval", "replay", "rollout")
    )
    operator_ok = sum(1 for e in rec if (e.get("summary") or {}).get("transport_success"))
    lines = [
        "# magvla demo report",
        "",
        f"Made by `magvla demo --out {out}` on the simulated rig in {sum(t for _, t in timings) / 60:.1f} min. "
        "Every number below comes from this run.",
        "",
        "## Data",
        "",
        f"- Recorded {len(rec)} episodes (tasks {', '.join(TASKS)}) with the scripted operator; it completed "
        f"{operator_ok} of them (cargo in the goal).",
        f"- Phase labels from motion cues: frame accuracy {labels.get('frame_accuracy', float('nan')):.4f} against "
        f"the simulator's ground truth, median switch-time error "
        f"{(labels.get('switch_time_error_s') or {}).get('median')} s.",
        "- Dataset (LeRobot v3, 10 Hz): "
        + ", ".join(f"{s} {ds['episodes'][s]} episodes / {ds['frames'][s]} frames" for s in ("train", "val", "test"))
        + ".",
        "",
        "## Training",
        "",
        f"`cpu` preset, {tr['steps']} steps; final train loss {tr['final_train_loss']:.4f}; "
        f"val RMSE {tr['val'].get('rmse_overall', float('nan')):.2f} ticks. Trainable parameters: "
        f"{tr['trainable']['trainable']:,} (LoRA {tr['trainable']['lora']:,}).",
        "",
        "![loss curve](RUN/loss.png)",
        "",
        "## Offline metrics on the test split",
        "",
        markdown_table({"Mag-VLA (cpu preset)": ev}),
        "",
        "![direction accuracy](eval/direction.png)",
        "",
        f"Phase timeline of test episode 0 (task {rep['task']}; phase accuracy "
        f"{100 * rep['phase_accuracy_overall']:.1f}%):",
        "",
        "![phase timeline](phase_timeline.png)",
        "",
        "Predictions against the recorded episode, in Rerun: `rerun replay_test0.rrd`.",
        "",
        "## Closed loop on the simulated rig",
        "",
        "| task | trials | approach success | transport success |",
        "|---|---:|---:|---:|",
        *[
            f"| {t} | {r['trials']} | {_pct(r['approach_success_rate'])} | {_pct(r['transport_success_rate'])} |"
            for t, r in roll.items()
        ],
        "",
        "The paper's real-robot figures (7B backbone, 5000 GPU steps) are 90% approach on every task and "
        "80 / 70 / 50% transport on A / B / C; this demo trains a tiny random backbone for a few minutes on a CPU, "
        "so expect far less — docs/results.md has the paper-scale simulated benchmark.",
        "",
        "## Stages",
        "",
        "| stage | time (s) |",
        "|---|---:|",
        *[f"| {name} | {t:.0f} |" for name, t in timings],
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


DEMO_MARKER = ".magvla-demo"


@user_errors
def demo(
    out: Annotated[Path, typer.Option(help="Output folder (RAW, DS, RUN, eval, report.md, ...).")] = Path("demo"),
    episodes: Annotated[int, typer.Option(help="Simulated episodes per task.")] = 4,
    steps: Annotated[int, typer.Option(help="Training steps of the cpu preset.")] = 250,
    trials: Annotated[int, typer.Option(help="Closed-loop trials per task.")] = 2,
    seed: Annotated[int, typer.Option(help="Seed of the first recorded episode.")] = 0,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing output folder.")] = False,
    quick: Annotated[
        bool,
        typer.Option(
            help="Tiny sizes (1 short episode per task, 2 steps, 2 s trials, x264 ultrafast videos): a check."
        ),
    ] = False,
) -> None:
    """Run the whole pipeline on the simulated rig — record, label, build the dataset, train the cpu preset,
    evaluate, replay a test episode, roll the policy out in closed loop — and write OUT/report.md with the
    metrics table, plots and success rates. No hardware, GPU or downloads; about 6 minutes on 2 cores.

      magvla demo --out demo
    """
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: is a file; give a folder for the demo's outputs")
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise UserError(f"{out}: already exists and is not empty; pass --overwrite to replace it")
        if not ((out / DEMO_MARKER).is_file() or (out / "report.md").is_file()):
            raise UserError(f"{out}: not a magvla demo output (no {DEMO_MARKER}); --overwrite replaces only a demo")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / DEMO_MARKER).write_text("made by magvla demo; --overwrite may replace this folder\n")
    console = Console(stderr=True)
    stages = Stages(console)
    episodes, steps, trials = (1, 2, 1) if quick else (episodes, steps, trials)
    raw, ds, run = out / "RAW", out / "DS", out / "RUN"
    facts = _run_stages(stages, console, out, raw, ds, run, episodes, steps, trials, seed, quick)
    report = write_report(out, facts, stages.timings)
    total = sum(t for _, t in stages.timings)
    made = [
        (report, "the report: metrics table, plots, closed-loop success"),
        (raw, "raw session (MCAP per episode)"),
        (ds, "LeRobot dataset, train/val/test"),
        (run, "trained policy, metrics.jsonl, loss.png, checkpoints"),
        (out / "eval", "metrics.json, table.md, direction.png"),
        (out / "phase_timeline.png", "phase timeline of test episode 0"),
        (out / "replay_test0.rrd", "predictions vs recording (open with: rerun FILE)"),
        *[(out / f"rollout_{t}.json", f"closed-loop trials, task {t}") for t in TASKS],
    ]
    console.print(f"\n[bold]demo done in {total / 60:.1f} min[/]; made:")
    for path, what in made:
        console.print(f"  {path}  — {what}")


def _run_stages(
    stages: Stages,
    console: Console,
    out: Path,
    raw: Path,
    ds: Path,
    run: Path,
    episodes: int,
    steps: int,
    trials: int,
    seed: int,
    quick: bool,
) -> dict[str, Any]:
    """Every stage of the pipeline, by its library call; returns what the report says of each."""
    from dataclasses import asdict, replace
    from functools import partial

    from cli.progress import TrainBar
    from magvla_data.dataset.build import BuildConfig, build_dataset
    from magvla_data.labels.sessions import label_sessions
    from magvla_data.record.session import Session
    from magvla_data.record.sim_recorder import SimRecordConfig, record_sim_session
    from magvla_model.evaluate import evaluate_run, policy_dir
    from magvla_model.policy import MagVLAPolicy
    from magvla_model.presets import get_preset
    from magvla_model.replay import phase_timeline_plot, replay, save_rerun
    from magvla_model.rollout import rollout
    from magvla_model.rollout_config import RolloutConfig
    from magvla_model.tables import write_evaluation
    from magvla_model.train import train

    max_duration_s, trial_s = (8.0, 2.0) if quick else (60.0, 45.0)
    for k, task in enumerate(TASKS):
        config = SimRecordConfig(task=task, episodes=episodes, seed=seed + 100 * k, max_duration_s=max_duration_s)
        command = ["record", "--backend", "sim", "--task", task, "--episodes", str(episodes), "--seed",
                   str(config.seed), "--out", str(raw), "--max-duration", f"{max_duration_s:g}"]  # fmt: skip
        stages.run(f"record task {task}", command, partial(record_sim_session, raw, config))
    with Session.open(raw) as session:
        recorded = [asdict(e) for e in session.episodes]
    labels = stages.run("label phases", ["label-phases", str(raw)], lambda: label_sessions([raw]))
    # --quick's 8 s episodes end at --max-duration; a check, so its videos take x264's fastest preset
    build = BuildConfig(include_timeout=True, vcodec="h264", preset="ultrafast") if quick else BuildConfig()
    quick_build = ["--include-timeout", "--vcodec", build.vcodec, "--preset", str(build.preset)] if quick else []
    command = ["build-dataset", str(raw), "--out", str(ds), *quick_build]
    dataset = stages.run("build dataset", command, lambda: build_dataset([raw], ds, build))
    preset = get_preset("cpu")
    train_config = replace(preset.train, steps=steps)
    command = ["train", str(ds), "--out", str(run), "--preset", "cpu", "--steps", str(steps)]
    if quick:
        train_config = replace(train_config, batch_size=4, micro_batch=min(train_config.micro_batch, 4), eval_every=2)
        command += ["--batch-size", "4", "--eval-every", "2"]
    trained = stages.run(
        "train",
        command,
        lambda: train(ds, run, preset.policy, train_config, preset="cpu", callback=TrainBar(console, False))[0],
    ).to_dict()
    evaluated = stages.run(
        "evaluate",
        ["evaluate", str(run), "--dataset", str(ds / "test"), "--out", str(out / "eval")],
        lambda: evaluate_run(run, ds / "test"),
    )
    write_evaluation({run.name: evaluated}, out / "eval")
    policy = MagVLAPolicy.from_pretrained(policy_dir(run))

    def replay_test0() -> dict[str, Any]:
        from magvla_model.data import SplitData

        data = SplitData.for_policy(ds / "test", policy.config)
        pred, metrics = replay(policy, data, 0)
        save_rerun(pred, data, out / "replay_test0.rrd")
        phase_timeline_plot(pred, out / "phase_timeline.png", f"episode 0 ({metrics['task']})")
        return metrics

    replayed = stages.run(
        "replay",
        [
            "replay",
            str(run),
            "--dataset",
            str(ds / "test"),
            "--episode",
            "0",
            "--save",
            str(out / "replay_test0.rrd"),
            "--plot",
            str(out / "phase_timeline.png"),
        ],  # fmt: skip
        replay_test0,
    )
    rollouts = {}
    for task in TASKS:
        trial = RolloutConfig(task=task, trials=trials, max_duration_s=trial_s)
        command = ["rollout", str(run), "--task", task, "--trials", str(trials), "--max-duration", f"{trial_s:g}",
                   "--out", str(out / f"rollout_{task}.json")]  # fmt: skip
        rollouts[task] = stages.run(f"rollout task {task}", command, partial(rollout, policy, trial))
        (out / f"rollout_{task}.json").write_text(json.dumps(rollouts[task], indent=1))
    return {
        "record": recorded,
        "labels": labels,
        "dataset": dataset,
        "train": trained,
        "eval": evaluated,
        "replay": replayed,
        "rollout": rollouts,
    }
