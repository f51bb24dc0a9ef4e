"""Offline evaluation: a trained policy's chunks and phases on a dataset split, and the paper's metrics.

Windows are evaluated in dataset order with a frame-feature cache, so each frame passes the vision tower once
(the result equals encoding every window's 4 frames; ``tests/model/test_cache.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from magvla_data.errors import BadInput
from magvla_model.cache import FrameFeatureCache
from magvla_model.data import SplitData, batch_to
from magvla_model.metrics import all_metrics
from magvla_model.policy import MagVLAPolicy


@dataclass
class Predictions:
    """Per sample (N): rows, predicted and true chunks (N, K, 4) ticks, valid (N, K), phases, phase probs."""

    rows: np.ndarray
    pred: np.ndarray
    true: np.ndarray
    valid: np.ndarray
    phase_true: np.ndarray
    phase_pred: np.ndarray
    phase_prob: np.ndarray

    def metrics(self) -> dict[str, Any]:
        return all_metrics(self.pred, self.true, self.valid, self.phase_true, self.phase_pred)

    def subset(self, mask: np.ndarray) -> Predictions:
        return Predictions(*(getattr(self, f)[mask] for f in self.__dataclass_fields__))


@torch.no_grad()
def predict_split(
    policy: MagVLAPolicy,
    data: SplitData,
    rows: np.ndarray | None = None,
    batch_size: int = 16,
    seed: int = 0,
    on_batch: Callable[[int], None] | None = None,
    losses: list[float] | None = None,
) -> Predictions:
    """Predict every sample (or ``rows``) of a split in eval mode; generative heads sample with a seeded generator.

    With ``losses`` (a list), each batch's training loss is appended too, computed on the same frame features:
    validation during training runs the vision tower once per frame, not once for the loss and once for metrics.
    """
    rows = data.samples if rows is None else np.asarray(rows)
    was_training = policy.training
    policy.eval()
    cache = FrameFeatureCache(policy.backbone, capacity=max(64, 4 * batch_size * data.history))
    gen = torch.Generator(device=policy.state_mean.device).manual_seed(seed)
    dev = policy.state_mean.device
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("pred", "true", "valid", "phase_true", "phase_pred", "prob")}
    try:
        for start in range(0, len(rows), batch_size):
            b = batch_to(data.batch(rows[start : start + batch_size]), dev)
            features = [
                cache.window(ids, list(frames)) for ids, frames in zip(b["frame_ids"], b["frames"], strict=True)
            ]
            if losses is not None:
                losses.append(float(policy(b | {"frames": None, "frame_features": features})["loss"]))
            chunk, prob = policy.predict(
                None,
                b["prompts"],
                b["state"],
                b["state_history"],
                frame_features=features,
                generator=gen,
            )
            out["pred"].append(chunk.float().cpu().numpy())
            out["true"].append(b["actions"].cpu().numpy())
            out["valid"].append(b["action_valid"].cpu().numpy())
            out["phase_true"].append(b["phase"].cpu().numpy())
            out["prob"].append(prob.float().cpu().numpy())
            out["phase_pred"].append(out["prob"][-1].argmax(-1))
            if on_batch is not None:
                on_batch(len(b["rows"]))
    finally:
        policy.train(was_training)
    cat = {k: np.concatenate(v) for k, v in out.items()}
    return Predictions(rows, cat["pred"], cat["true"], cat["valid"], cat["phase_true"], cat["phase_pred"], cat["prob"])


def policy_dir(run: Path) -> Path:
    """A run folder's final policy (RUN/policy), or a saved policy folder itself."""
    run = Path(run)
    if (run / "policy" / "config.json").is_file():
        return run / "policy"
    if (run / "config.json").is_file() and (run / "heads.safetensors").is_file():
        return run
    raise FileNotFoundError(f"{run}: not a training run or a saved policy (no policy/config.json)")


def per_task(pred: Predictions, data: SplitData) -> dict[str, dict[str, Any]]:
    """Metrics per task letter (from the dataset's split.json)."""
    letters = np.array([data.tasks[int(data.episode[r])] for r in pred.rows])
    return {t: pred.subset(letters == t).metrics() for t in sorted(set(letters.tolist()))}


class EvaluateError(BadInput):
    """A run or a split that cannot be evaluated; the message names it and the cause."""


def run_names(runs: list[Path], names: list[str] | None = None) -> list[str]:
    """A column name per run: ``names``, else the folder names, else (when those repeat) the paths."""
    if names and len(names) != len(runs):
        raise EvaluateError(f"--name given {len(names)} times for {len(runs)} runs")
    labels = names or [Path(r).name for r in runs]
    return labels if len(set(labels)) == len(labels) else [str(r) for r in runs]


def evaluate_run(
    run: Path,
    split: Path,
    on_start: Callable[[int], None] | None = None,
    on_batch: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """The paper's metrics of a trained run (or saved policy) on a dataset split, overall and per task.

    ``on_start(samples)`` is called before predicting, ``on_batch(n)`` after each batch of n samples.
    """
    split = Path(split)
    if not (split / "meta" / "info.json").is_file():
        raise EvaluateError(f"{split}: not a dataset split (expected e.g. DS/test with meta/info.json)")
    try:
        folder = policy_dir(run)
    except FileNotFoundError as exc:
        raise EvaluateError(str(exc)) from None
    policy = MagVLAPolicy.from_pretrained(folder)
    data = SplitData.for_policy(split, policy.config)
    if on_start is not None:
        on_start(len(data.samples))
    pred = predict_split(policy, data, on_batch=on_batch)
    return pred.metrics() | {
        "run": str(run),
        "head": policy.config.head.kind,
        "backbone": policy.config.backbone.name,
        "per_task": per_task(pred, data),
    }
