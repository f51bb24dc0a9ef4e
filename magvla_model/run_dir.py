"""A training run's folder: what ``train`` writes, and how a resumed run finds where it left off.

    RUN/
      config.json               preset, dataset, policy and train configuration, processes, accumulation
      metrics.jsonl             one record per logged step: {"step", "split": "train" | "val", ...}
      loss.png                  train loss (and its moving average) and val loss against the step
      checkpoints/step-NNNNNN/  training_state.pt (trainable weights, optimiser, scheduler, step), policy/
      policy/                   the final policy (``MagVLAPolicy.save``)
      train_summary.json        ``TrainResult``

Only the main process writes (``main=False`` makes every write a no-op). A checkpoint appears whole or not at all
(written as ``step-NNNNNN.partial``, then renamed); on resume, metrics logged after the checkpoint are dropped, so
the resumed run's log reads as an uninterrupted one.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from magvla_model.config import PolicyConfig
from magvla_model.policy import MagVLAPolicy


class TrainError(ValueError):
    """A run that cannot start or continue; the message names the path and the cause."""


class RunDir:
    """The run folder ``root``; writes happen on the main process only.

    Args:
        root: The run folder RUN.
        main: Whether this is the process that writes.
    """

    def __init__(self, root: Path, main: bool = True) -> None:
        self.root = Path(root)
        self.main = main

    @property
    def metrics_path(self) -> Path:
        return self.root / "metrics.jsonl"

    # -- before the run ----------------------------------------------------------------------------------------
    def latest_checkpoint(self) -> Path | None:
        ckpts = sorted((self.root / "checkpoints").glob("step-*/training_state.pt"))
        return ckpts[-1].parent if ckpts else None

    def check_start(self, resume: bool, policy_config: PolicyConfig) -> Path | None:
        """The checkpoint to resume from (None: a new run); refuses a used folder or another configuration."""
        if self.root.exists() and not resume and any(self.root.iterdir()):
            raise TrainError(f"{self.root}: already exists and is not empty (use --resume to continue it)")
        ckpt = self.latest_checkpoint() if resume else None
        config = self.root / "config.json"
        if ckpt is not None and config.is_file():
            saved = json.loads(config.read_text())["policy"]
            if saved != json.loads(json.dumps(asdict(policy_config))):
                raise TrainError(
                    f"{self.root}: was trained with another policy configuration; resume it with the same preset"
                )
        return ckpt

    @staticmethod
    def load_state(ckpt: Path) -> dict[str, Any]:
        """A checkpoint's training state: ``trainable``, ``optimizer``, ``scheduler``, ``step``."""
        return dict(torch.load(ckpt / "training_state.pt", map_location="cpu", weights_only=False))

    def create(self, config: dict[str, Any], resumed_at: int | None) -> None:
        """Make the folder, write config.json; on resume, drop what was logged after the checkpoint's step."""
        if not self.main:
            return
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / "config.json").write_text(json.dumps(config, indent=1))
        if resumed_at is not None and self.metrics_path.is_file():
            lines = self.metrics_path.read_text().splitlines()
            kept = [line for line in lines if json.loads(line)["step"] <= resumed_at]
            self.metrics_path.write_text("".join(line + "\n" for line in kept))

    # -- while it runs -----------------------------------------------------------------------------------------
    def log(self, record: dict[str, Any]) -> None:
        """Append one record to metrics.jsonl."""
        if self.main:
            with self.metrics_path.open("a") as f:
                f.write(json.dumps(record) + "\n")

    def checkpoint(self, step: int, policy: MagVLAPolicy, optimizer: Any, scheduler: Any) -> None:
        """RUN/checkpoints/step-NNNNNN: the trainable weights, optimiser and scheduler state, and the policy."""
        if not self.main:
            return
        folder = self.root / "checkpoints" / f"step-{step:06d}"
        tmp = folder.with_name(folder.name + ".partial")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        trainable_names = {n for n, p in policy.named_parameters() if p.requires_grad}
        trainable = {k: v.detach().cpu() for k, v in policy.state_dict().items() if k in trainable_names}
        state = {"trainable": trainable, "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict()}
        torch.save(state | {"step": step}, tmp / "training_state.pt")
        policy.save(tmp / "policy")
        shutil.rmtree(folder, ignore_errors=True)
        tmp.rename(folder)
        loss_plot(self.metrics_path, self.root / "loss.png")

    # -- at the end --------------------------------------------------------------------------------------------
    def finish(self, policy: MagVLAPolicy, summary: dict[str, Any]) -> None:
        """RUN/policy and RUN/train_summary.json."""
        if not self.main:
            return
        final = self.root / "policy"
        shutil.rmtree(final, ignore_errors=True)
        policy.save(final)
        (self.root / "train_summary.json").write_text(json.dumps(summary, indent=1))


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
