"""Training: one process or many (``accelerate launch`` / ``torchrun``, DDP), with checkpoints and exact resume.

    DS/train ──► SplitData (frames decoded once, cached) ──► normalisation stats (train split only)
    step s: rows = seeded draw (seed, s) of batch_size samples, the same for any process count;
            process r of W takes micro-batches r, r+W, ... and accumulates batch_size / (micro_batch W) of them
    every eval_every: val loss + the paper's metrics on val_samples of DS/val ──► metrics.jsonl, loss.png
    every save_every: RUN/checkpoints/step-NNNNNN/{training_state.pt, policy/}; the end: RUN/policy/

Everything random in a step (the draw, augmentation, dropout, teacher forcing, noise of generative heads) is
seeded from (seed, step, process, micro-batch), so a resumed run continues exactly as an uninterrupted one
(``tests/model/test_train.py``).
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from magvla_model.backbones import weights_source
from magvla_model.backbones.base import require_weights
from magvla_model.config import PolicyConfig
from magvla_model.data import SplitData, batch_to
from magvla_model.evaluate import predict_split
from magvla_model.policy import MagVLAPolicy, NormStats
from magvla_model.presets import TrainConfig


class TrainError(ValueError):
    """A run that cannot start; the message names the path and the cause."""


@dataclass
class TrainResult:
    run: Path
    steps: int
    final_train_loss: float
    val: dict[str, Any]
    trainable: dict[str, int]
    processes: int
    accumulation: int
    resumed_from: int | None
    wall_s: float = 0.0  # this call's wall time, including data loading

    def to_dict(self) -> dict[str, Any]:
        return asdict(self) | {"run": str(self.run)}


def _seed_of(*parts: int) -> int:
    return int(np.random.SeedSequence(list(parts)).generate_state(1)[0])


def step_rows(seed: int, step: int, n: int, batch_size: int) -> np.ndarray:
    """The samples of optimiser step ``step``: a seeded draw without replacement (with, if n < batch_size)."""
    rng = np.random.default_rng([seed, step])
    return rng.choice(n, size=batch_size, replace=n < batch_size)


def _lr_lambda(cfg: TrainConfig) -> Callable[[int], float]:
    def f(step: int) -> float:
        if step < cfg.warmup_steps:
            return (step + 1) / (cfg.warmup_steps + 1)
        progress = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))

    return f


def latest_checkpoint(run: Path) -> Path | None:
    ckpts = sorted((Path(run) / "checkpoints").glob("step-*/training_state.pt"))
    return ckpts[-1].parent if ckpts else None


def val_rows(n: int, count: int) -> np.ndarray:
    return np.arange(n) if count == 0 or count >= n else np.linspace(0, n - 1, count).round().astype(np.int64)


def train(
    ds_root: Path,
    run: Path,
    policy_config: PolicyConfig,
    train_config: TrainConfig,
    preset: str = "custom",
    resume: bool = False,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> tuple[TrainResult, MagVLAPolicy]:
    """Train a policy on DS/train, validating on DS/val; returns the summary and the (unwrapped) policy."""
    from accelerate import Accelerator, DistributedDataParallelKwargs

    started = time.perf_counter()
    ds_root, run = Path(ds_root), Path(run)
    for split in ("train", "val"):
        if not (ds_root / split / "meta" / "info.json").is_file():
            raise TrainError(f"{ds_root}: no {split} split (expected {ds_root / split}/meta/info.json)")
    weights = weights_source(policy_config.backbone)
    if weights is not None:  # before any data work: missing weights are one line at once
        require_weights(*weights)
    cfg = train_config
    accelerator = Accelerator(
        cpu=not torch.cuda.is_available(),
        kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)],
    )
    world, rank = accelerator.num_processes, accelerator.process_index
    micro_batch = min(cfg.micro_batch, max(1, cfg.batch_size // world))  # micro_batch is an upper bound
    if cfg.batch_size % (micro_batch * world):
        raise TrainError(
            f"batch size {cfg.batch_size} is not a multiple of micro batch {micro_batch} x {world} processes"
        )
    accumulation = cfg.batch_size // (micro_batch * world)
    main = accelerator.is_main_process
    ckpt = latest_checkpoint(run) if resume else None
    if run.exists() and not resume and any(run.iterdir()):  # every rank checks, before anyone writes
        raise TrainError(f"{run}: already exists and is not empty (use --resume to continue it)")
    if ckpt is not None and (run / "config.json").is_file():
        saved = json.loads((run / "config.json").read_text())["policy"]
        if saved != json.loads(json.dumps(asdict(policy_config))):
            raise TrainError(f"{run}: was trained with another policy configuration; resume it with the same preset")
    train_data = SplitData.for_policy(ds_root / "train", policy_config)
    val_data = SplitData.for_policy(ds_root / "val", policy_config)
    stats = NormStats(**train_data.stats())
    torch.manual_seed(_seed_of(cfg.seed, 0xC0FFEE))
    policy = MagVLAPolicy(policy_config, stats)
    params = [p for p in policy.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, _lr_lambda(cfg))
    start = 0
    if ckpt is not None:
        state = torch.load(ckpt / "training_state.pt", map_location="cpu", weights_only=False)
        policy.load_state_dict(state["trainable"], strict=False)
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start = int(state["step"])
    model, optimizer = accelerator.prepare(policy, optimizer)
    device = accelerator.device
    unwrapped: MagVLAPolicy = accelerator.unwrap_model(model)

    if main:  # only now: a run that fails on its data or its model leaves no folder behind
        run.mkdir(parents=True, exist_ok=True)
    accelerator.wait_for_everyone()
    if main:
        (run / "config.json").write_text(
            json.dumps(
                {
                    "preset": preset,
                    "dataset": str(ds_root),
                    "policy": asdict(policy_config),
                    "train": asdict(cfg),
                    "processes": world,
                    "accumulation": accumulation,
                },
                indent=1,
            )
        )
    metrics_path = run / "metrics.jsonl"
    if main and ckpt is not None and metrics_path.is_file():  # drop what was logged after the checkpoint
        kept = [line for line in metrics_path.read_text().splitlines() if json.loads(line)["step"] <= start]
        metrics_path.write_text("".join(line + "\n" for line in kept))

    def write(record: dict[str, Any]) -> None:
        if main:
            with metrics_path.open("a") as f:
                f.write(json.dumps(record) + "\n")

    def validate(step: int) -> dict[str, Any]:
        rows = val_rows(len(val_data), cfg.val_samples)
        losses: list[float] = []
        torch.manual_seed(_seed_of(cfg.seed, step, 0xE7A1))  # the generative heads' loss noise
        pred = predict_split(unwrapped, val_data, rows, batch_size=cfg.micro_batch, seed=cfg.seed, losses=losses)
        model.train()
        m = pred.metrics()
        return {"step": step, "split": "val", "loss": float(np.mean(losses))} | {
            k: m[k]
            for k in ("rmse_overall", "endpoint_mean", "direction_accuracy", "mean_cosine", "phase_accuracy_overall")
        }

    def checkpoint(step: int) -> None:
        if not main:
            return
        folder = run / "checkpoints" / f"step-{step:06d}"
        tmp = folder.with_name(folder.name + ".partial")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        trainable = {
            k: v.detach().cpu()
            for k, v in unwrapped.state_dict().items()
            if k in {n for n, p in unwrapped.named_parameters() if p.requires_grad}
        }
        torch.save(
            {
                "trainable": trainable,
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "step": step,
            },
            tmp / "training_state.pt",
        )
        unwrapped.save(tmp / "policy")
        shutil.rmtree(folder, ignore_errors=True)
        tmp.rename(folder)

    model.train()
    last_loss = float("nan")
    val: dict[str, Any] = {}
    bar = None
    if main and progress:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        console = Console(stderr=True)
        bar = Progress(
            TextColumn("train"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total} steps"),
            TextColumn("loss {task.fields[loss]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            disable=not console.is_terminal,
        )
        bar.start()
        task_id = bar.add_task("train", total=cfg.steps, completed=start, loss="-")
    try:
        for step in range(start, cfg.steps):
            rows = step_rows(cfg.seed, step, len(train_data), cfg.batch_size)
            totals = {"loss": 0.0, "action_loss": 0.0, "phase_loss": 0.0}
            for m_i in range(accumulation):
                k = m_i * world + rank
                micro = rows[k * micro_batch : (k + 1) * micro_batch]
                rng = np.random.default_rng([cfg.seed, step, rank, m_i])
                torch.manual_seed(_seed_of(cfg.seed, step, rank, m_i))
                batch = batch_to(train_data.batch(micro, cfg.augment, rng), device)
                sync = accelerator.no_sync(model) if m_i < accumulation - 1 else contextlib.nullcontext()
                with sync:
                    out = model(batch)
                    accelerator.backward(out["loss"] / accumulation)
                for key in totals:
                    totals[key] += float(out[key].detach()) / accumulation
            if cfg.grad_clip > 0:
                accelerator.clip_grad_norm_(params, cfg.grad_clip)
            optimizer.step()
            scheduler.step()
            optimizer.zero_grad(set_to_none=True)
            last_loss = totals["loss"]
            done = step + 1
            if done % cfg.log_every == 0 or done == cfg.steps:
                write({"step": done, "split": "train", "lr": scheduler.get_last_lr()[0], **totals})
            if main and (done % cfg.eval_every == 0 or done == cfg.steps):  # other ranks wait at the next step
                val = validate(done)
                write(val)
                if log and main:
                    log(
                        f"step {done}: val loss {val['loss']:.4f}, RMSE {val['rmse_overall']:.2f} ticks, "
                        f"phase acc {100 * val['phase_accuracy_overall']:.1f}%"
                    )
            if done % cfg.save_every == 0 or done == cfg.steps:
                checkpoint(done)
                if main:
                    loss_plot(metrics_path, run / "loss.png")
            if bar is not None:
                bar.update(task_id, completed=done, loss=f"{last_loss:.4f}")
    finally:
        if bar is not None:
            bar.stop()
    accelerator.wait_for_everyone()
    if main:
        final = run / "policy"
        shutil.rmtree(final, ignore_errors=True)
        unwrapped.save(final)
    result = TrainResult(
        run,
        cfg.steps,
        last_loss,
        val,
        unwrapped.trainable_parameters(),
        world,
        accumulation,
        start if ckpt is not None else None,
        time.perf_counter() - started,
    )
    if main:
        (run / "train_summary.json").write_text(json.dumps(result.to_dict(), indent=1))
    return result, unwrapped


def loss_plot(metrics_path: Path, out: Path) -> None:
    """Train loss (and its moving average) and val loss against the step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = [json.loads(line) for line in Path(metrics_path).read_text().splitlines() if line.strip()]
    tr = [(r["step"], r["loss"]) for r in records if r["split"] == "train"]
    va = [(r["step"], r["loss"]) for r in records if r["split"] == "val"]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if tr:
        s, v = np.array(tr).T
        ax.plot(s, v, color="#9bb7d4", lw=1, label="train")
        if len(v) >= 5:
            k = max(1, len(v) // 10)
            ax.plot(
                s[k - 1 :],
                np.convolve(v, np.ones(k) / k, mode="valid"),
                color="#3b6ea8",
                lw=2,
                label=f"train (mean of {k})",
            )
    if va:
        s, v = np.array(va).T
        ax.plot(s, v, "o-", color="#d98c3f", lw=2, label="val")
    ax.set_xlabel("step")
    ax.set_ylabel("loss (SmoothL1 + λ·CE)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(out)
