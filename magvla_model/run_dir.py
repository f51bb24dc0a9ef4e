"""A training run's folder: what ``train`` writes, and how a resumed run finds where it left off.

    RUN/
      config.json               preset, dataset, policy and train configuration, processes, accumulation
      metrics.jsonl             one record per logged step: {"step", "split": "train" | "val", ...}
      loss.png                  train loss (and its moving average) and val loss against the step
      checkpoints/step-NNNNNN/  training_state.{safetensors,json} (trainable weights, optimiser, scheduler, step:
                                training_state.py; never a pickle), policy/
      policy/                   the final policy (``MagVLAPolicy.save``)
      train_summary.json        ``TrainResult``

Only the main process writes (``main=False`` makes every write a no-op). Every file appears whole or not at all: a
checkpoint is written as ``step-NNNNNN.partial`` and renamed, the JSON files and the final policy through a
temporary name. Resume takes the newest whole checkpoint: a ``.partial`` one (a kill while it was written) is never
a candidate, and a damaged one is named and passed over for the one before it. On resume, metrics logged after the
checkpoint (and a line cut short by a kill) are dropped, so the resumed run's log reads as an uninterrupted one.
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from magvla_data.atomic import fsync_dir, replace_folder, temp_name, write_atomic
from magvla_data.errors import BadInput
from magvla_model.config import PolicyConfig
from magvla_model.policy import MagVLAPolicy
from magvla_model.training_state import DamagedCheckpoint, load_training_state, save_training_state

CHECKPOINT_NAME = re.compile(r"step-(\d{6,})")  # a whole checkpoint; ``step-N.partial`` is one being written


class TrainError(BadInput):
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
        self.damaged: list[str] = []  # what the last ``latest_checkpoint`` passed over, one line each
        self._loaded: tuple[Path, dict[str, Any]] | None = None

    @property
    def metrics_path(self) -> Path:
        return self.root / "metrics.jsonl"

    # -- before the run ----------------------------------------------------------------------------------------
    def checkpoints(self) -> list[Path]:
        """The whole checkpoint folders, newest first (``.partial`` ones are being written, or were when killed)."""
        folder = self.root / "checkpoints"
        if not folder.is_dir():
            return []
        found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := CHECKPOINT_NAME.fullmatch(p.name))]
        return [p for _, p in sorted(found, reverse=True) if p.is_dir()]

    def latest_checkpoint(self) -> Path | None:
        """The newest whole checkpoint whose training state loads (``damaged`` lists those passed over)."""
        self.damaged = []
        for ckpt in self.checkpoints():
            try:
                self._loaded = (ckpt, self._read_state(ckpt))
            except DamagedCheckpoint as exc:
                self.damaged.append(str(exc))
                continue
            return ckpt
        return None

    def check_start(self, resume: bool, policy_config: PolicyConfig) -> Path | None:
        """The checkpoint to resume from (None: a new run); refuses a used folder or another configuration."""
        if self.root.exists() and not self.root.is_dir():
            raise TrainError(f"{self.root}: is a file, not a run folder")
        if self.root.exists() and not resume and any(self.root.iterdir()):
            raise TrainError(f"{self.root}: already exists and is not empty (use --resume to continue it)")
        ckpt = self.latest_checkpoint() if resume else None
        if resume and ckpt is None and self.damaged:
            raise TrainError(f"{self.root}: no whole checkpoint to resume from; {self.damaged[0]}")
        config = self.root / "config.json"
        if ckpt is not None and config.is_file():
            try:
                saved = json.loads(config.read_text())["policy"]
            except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
                raise TrainError(f"{config}: damaged ({exc}); it records the run's configuration") from None
            if saved != json.loads(json.dumps(asdict(policy_config))):
                raise TrainError(
                    f"{self.root}: was trained with another policy configuration; resume it with the same preset"
                )
        return ckpt

    def load_state(self, ckpt: Path) -> dict[str, Any]:
        """A checkpoint's training state: ``trainable``, ``optimizer``, ``scheduler``, ``step`` (read once: the
        state ``latest_checkpoint`` checked is the one returned)."""
        if self._loaded is not None and self._loaded[0] == ckpt:
            return self._loaded[1]
        return self._read_state(ckpt)

    @staticmethod
    def _read_state(ckpt: Path) -> dict[str, Any]:
        state = load_training_state(ckpt)
        if not {"trainable", "optimizer", "scheduler", "step"} <= set(state) or not isinstance(state["step"], int):
            raise DamagedCheckpoint(f"{ckpt}: the training state lacks trainable, optimizer, scheduler or step")
        return state

    def create(self, config: dict[str, Any], resumed_at: int | None) -> None:
        """Make the folder, write config.json; on resume, drop what was logged after the checkpoint's step."""
        if not self.main:
            return
        self.root.mkdir(parents=True, exist_ok=True)
        write_atomic(self.root / "config.json", json.dumps(config, indent=1))
        if resumed_at is not None and self.metrics_path.is_file():
            kept = [line for line, record in _records(self.metrics_path) if record["step"] <= resumed_at]
            write_atomic(self.metrics_path, "".join(line + "\n" for line in kept))

    def last_record(self, split: str) -> dict[str, Any]:
        """The last ``split`` ("train" or "val") record in metrics.jsonl ({} if none): what a resumed run reports
        until it logs again."""
        if not self.metrics_path.is_file():
            return {}
        found = [r for _, r in _records(self.metrics_path) if r.get("split") == split]
        return found[-1] if found else {}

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
        try:
            save_training_state(tmp, state | {"step": step})
            policy.save(tmp / "policy")
            fsync_dir(tmp)
            replace_folder(tmp, folder)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        loss_plot(self.metrics_path, self.root / "loss.png")

    # -- at the end --------------------------------------------------------------------------------------------
    def finish(self, policy: MagVLAPolicy, summary: dict[str, Any]) -> None:
        """RUN/policy and RUN/train_summary.json."""
        if not self.main:
            return
        final = self.root / "policy"
        tmp = temp_name(final, "partial")
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            policy.save(tmp)
            replace_folder(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        write_atomic(self.root / "train_summary.json", json.dumps(summary, indent=1))


def _records(metrics_path: Path) -> list[tuple[str, dict[str, Any]]]:
    """metrics.jsonl's lines with their records; a line a kill cut short (or any that does not parse) is left out."""
    out: list[tuple[str, dict[str, Any]]] = []
    if not Path(metrics_path).is_file():  # nothing logged yet (a checkpoint before the first log line)
        return out
    for line in Path(metrics_path).read_text(errors="replace").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(record, dict) and isinstance(record.get("step"), int):
            out.append((line, record))
    return out


def loss_plot(metrics_path: Path, out: Path) -> None:
    """Train loss (and its moving average) and val loss against the step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = [r for _, r in _records(metrics_path) if isinstance(r.get("loss"), int | float)]
    tr = [(r["step"], r["loss"]) for r in records if r.get("split") == "train"]
    va = [(r["step"], r["loss"]) for r in records if r.get("split") == "val"]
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
