"""Training: one process or many (``accelerate launch`` / ``torchrun``, DDP), with checkpoints and exact resume.

    DS/train ──► SplitData (frames decoded once, cached) ──► normalisation stats (train split only)
    step s: rows = seeded draw (seed, s) of batch_size samples, the same for any process count;
            process r of W takes micro-batches r, r+W, ... and accumulates batch_size / (micro_batch W) of them
    every eval_every: val loss + the paper's metrics on val_samples of DS/val ──► metrics.jsonl, loss.png
    every save_every: RUN/checkpoints/step-NNNNNN/{training_state.safetensors + .json, policy/}; the end: RUN/policy/
    (the run folder, its checkpoints and resume: ``run_dir.py``; what a caller sees: ``TrainCallback``)

Everything random in a step (the draw, augmentation, dropout, teacher forcing, noise of generative heads) is
seeded from (seed, step, process, micro-batch), so a resumed run continues exactly as an uninterrupted one
(``tests/model/test_train.py``).
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from magvla_data.atomic import OutputLock
from magvla_data.errors import BadInput, as_environment_error
from magvla_model.backbones import weights_source
from magvla_model.backbones.base import require_weights
from magvla_model.config import PolicyConfig
from magvla_model.data import SplitData, batch_to
from magvla_model.evaluate import predict_split
from magvla_model.policy import MagVLAPolicy, NormStats
from magvla_model.presets import TrainConfig
from magvla_model.run_dir import RunDir, TrainError

__all__ = ["TrainCallback", "TrainError", "TrainResult", "keyframe_probabilities", "step_rows", "train", "val_rows"]


class TrainCallback(Protocol):
    """What a caller sees of a run (``cli/progress.py``'s ``TrainBar`` draws it). Called on the main process only."""

    def on_start(self, total_steps: int, start_step: int) -> None:
        """Before the first step (``start_step`` > 0 on resume)."""

    def on_step(self, done_steps: int, loss: float) -> None:
        """After each optimiser step, with its train loss."""

    def on_validation(self, record: dict[str, Any]) -> None:
        """After each validation: the metrics.jsonl record (step, loss, RMSE, direction and phase accuracy)."""

    def on_end(self) -> None:
        """After the last step, or when the run stops on an error."""

    def on_notice(self, message: str) -> None:
        """Something the user should know that does not stop the run (a damaged checkpoint passed over)."""


class _Silent:
    def on_start(self, total_steps: int, start_step: int) -> None:
        pass

    def on_step(self, done_steps: int, loss: float) -> None:
        pass

    def on_validation(self, record: dict[str, Any]) -> None:
        pass

    def on_end(self) -> None:
        pass

    def on_notice(self, message: str) -> None:
        pass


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


def step_rows(seed: int, step: int, n: int, batch_size: int, p: np.ndarray | None = None) -> np.ndarray:
    """The samples of optimiser step ``step``: a seeded draw without replacement (with, if n < batch_size),
    uniform or with the probabilities ``p`` (N,)."""
    rng = np.random.default_rng([seed, step])
    return rng.choice(n, size=batch_size, replace=n < batch_size, p=p)


def keyframe_probabilities(copycat_error: np.ndarray, weight: float) -> np.ndarray | None:
    """The step draw's probabilities for ``TrainConfig.keyframe_weight`` (None: uniform)."""
    if weight == 0:
        return None
    mean = float(copycat_error.mean())
    w = (1 - weight) + weight * (copycat_error / mean if mean > 0 else np.ones_like(copycat_error))
    w = np.maximum(w, 1e-6)  # every sample keeps a chance (a perfectly copyable one has e = 0)
    return w / w.sum()


def _lr_lambda(cfg: TrainConfig) -> Callable[[int], float]:
    def f(step: int) -> float:
        if step < cfg.warmup_steps:
            return (step + 1) / (cfg.warmup_steps + 1)
        progress = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))

    return f


def val_rows(n: int, count: int) -> np.ndarray:
    return np.arange(n) if count == 0 or count >= n else np.linspace(0, n - 1, count).round().astype(np.int64)


def train(
    ds_root: Path,
    run: Path,
    policy_config: PolicyConfig,
    train_config: TrainConfig,
    preset: str = "custom",
    resume: bool = False,
    callback: TrainCallback | None = None,
) -> tuple[TrainResult, MagVLAPolicy]:
    """Train a policy on DS/train, validating on DS/val, into the run folder ``run`` (``run_dir.py``).

    Returns the summary and the (unwrapped) policy. The writing process holds ``run``'s output lock throughout: a
    second ``train`` into the same folder (a new run or a resume) is refused, naming this one.
    """
    run = Path(run)
    writer = int(os.environ.get("RANK", "0")) == 0  # under torchrun / accelerate, process 0 writes
    if writer and not run.parent.is_dir():
        raise TrainError(f"{run.parent}: directory does not exist")
    try:
        with OutputLock(run, "magvla train") if writer else contextlib.nullcontext():
            return _train(Path(ds_root), run, policy_config, train_config, preset, resume, callback)
    except Exception as exc:
        refused = as_environment_error(exc, run)  # disk full while writing a checkpoint: name RUN, not a temp file
        if refused is not None and not isinstance(exc, BadInput):
            raise refused from exc
        raise


def _train(
    ds_root: Path,
    run: Path,
    policy_config: PolicyConfig,
    train_config: TrainConfig,
    preset: str,
    resume: bool,
    callback: TrainCallback | None,
) -> tuple[TrainResult, MagVLAPolicy]:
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
    run_dir = RunDir(run, main)
    ckpt = run_dir.check_start(resume, policy_config)  # every rank checks, before anyone writes
    train_data = SplitData.for_policy(ds_root / "train", policy_config)
    val_data = SplitData.for_policy(ds_root / "val", policy_config)
    stats = NormStats(**train_data.stats())
    samples = train_data.samples  # the draws index these (history-only rows are never drawn)
    weight = cfg.keyframe_weight
    draw_p = keyframe_probabilities(train_data.copycat_error()[samples], weight) if weight else None
    torch.manual_seed(_seed_of(cfg.seed, 0xC0FFEE))
    policy = MagVLAPolicy(policy_config, stats)
    params = [p for p in policy.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, _lr_lambda(cfg))
    start = 0
    if ckpt is not None:
        state = run_dir.load_state(ckpt)
        policy.load_state_dict(state["trainable"], strict=False)
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start = int(state["step"])
    model, optimizer = accelerator.prepare(policy, optimizer)
    device = accelerator.device
    unwrapped: MagVLAPolicy = accelerator.unwrap_model(model)

    # only now: a run that fails on its data or its model leaves no folder behind
    config = {
        "preset": preset,
        "dataset": str(ds_root),
        "policy": asdict(policy_config),
        "train": asdict(cfg),
        "processes": world,
        "accumulation": accumulation,
    }
    run_dir.create(config, start if ckpt is not None else None)
    accelerator.wait_for_everyone()
    view: TrainCallback = callback if callback is not None and main else _Silent()

    def validate(step: int) -> dict[str, Any]:
        rows = val_data.samples[val_rows(len(val_data.samples), cfg.val_samples)]
        losses: list[float] = []
        torch.manual_seed(_seed_of(cfg.seed, step, 0xE7A1))  # the generative heads' loss noise
        pred = predict_split(unwrapped, val_data, rows, batch_size=cfg.micro_batch, seed=cfg.seed, losses=losses)
        model.train()
        m = pred.metrics()
        return {"step": step, "split": "val", "loss": float(np.mean(losses))} | {
            k: m[k]
            for k in ("rmse_overall", "endpoint_mean", "direction_accuracy", "mean_cosine", "phase_accuracy_overall")
        }

    model.train()
    resumed = ckpt is not None and main
    last_loss = float(run_dir.last_record("train").get("loss", float("nan"))) if resumed else float("nan")
    val: dict[str, Any] = run_dir.last_record("val") if resumed else {}
    for damaged in run_dir.damaged:
        view.on_notice(f"passed over a damaged checkpoint: {damaged}")
    view.on_start(cfg.steps, start)
    try:
        for step in range(start, cfg.steps):
            rows = samples[step_rows(cfg.seed, step, len(samples), cfg.batch_size, draw_p)]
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
                run_dir.log({"step": done, "split": "train", "lr": scheduler.get_last_lr()[0], **totals})
            if main and (done % cfg.eval_every == 0 or done == cfg.steps):  # other ranks wait at the next step
                val = validate(done)
                run_dir.log(val)
                view.on_validation(val)
            if done % cfg.save_every == 0 or done == cfg.steps:
                run_dir.checkpoint(done, unwrapped, optimizer, scheduler)
            view.on_step(done, last_loss)
    finally:
        view.on_end()
    accelerator.wait_for_everyone()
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
    run_dir.finish(unwrapped, result.to_dict())
    return result, unwrapped
