"""The paper's offline metrics (its "Evaluation Metrics" section), on de-normalised chunks in ticks.

Inputs, for N samples with chunk K and action dimension 4:
    pred (N, K, 4), true (N, K, 4)   ticks per 10 Hz step
    valid (N, K)                     False for chunk steps past the episode's end (they are left out)
    phase_true (N,), phase_pred (N,) 0 approach, 1 transport

    rmse_overall      sqrt(mean of squared errors over samples, valid steps and the 4 dimensions)
    rmse_approach / rmse_transport   the same on samples whose true phase is approach / transport
    rmse_x_left ...   per action dimension
    endpoint_mean / endpoint_median  ||pred - true|| (4-D) at the chunk's last step, over samples whose whole
                      chunk is inside the episode
    direction_accuracy  fraction of moving steps with cos(pred, true) > 0, where a step is a valid chunk step's
                      4-D action and "moving" means ||true|| >= ``moving_threshold_ticks`` (default 5 ticks per
                      0.1 s: 50 ticks/s, a tenth of the operator's typical speed; below it the direction is noise)
    mean_cosine       the mean of the same cosine values
    phase_accuracy_overall / _approach / _transport

Numbers only: the paper's tables and charts of them are drawn by ``tables.py``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from magvla_data.contract import STATE_NAMES

MOVING_THRESHOLD_TICKS = 5.0


def _rmse(err: np.ndarray, mask: np.ndarray) -> float:
    """err (N, K, D), mask (N, K): sqrt of the mean squared error over masked steps and all D."""
    if not mask.any():
        return float("nan")
    return float(np.sqrt((err[mask] ** 2).mean()))


def action_metrics(
    pred: np.ndarray,
    true: np.ndarray,
    valid: np.ndarray,
    phase_true: np.ndarray,
    moving_threshold_ticks: float = MOVING_THRESHOLD_TICKS,
) -> dict[str, float]:
    pred, true = np.asarray(pred, np.float64), np.asarray(true, np.float64)
    valid, phase_true = np.asarray(valid, bool), np.asarray(phase_true)
    if pred.shape != true.shape or pred.ndim != 3 or valid.shape != pred.shape[:2]:
        raise ValueError(f"pred {pred.shape}, true {true.shape} and valid {valid.shape} do not match")
    err = pred - true
    out = {
        "rmse_overall": _rmse(err, valid),
        "rmse_approach": _rmse(err, valid & (phase_true == 0)[:, None]),
        "rmse_transport": _rmse(err, valid & (phase_true == 1)[:, None]),
    }
    for d, axis in enumerate(STATE_NAMES[: pred.shape[2]]):
        out[f"rmse_{axis}"] = _rmse(err[..., d : d + 1], valid)
    full = valid.all(axis=1)
    endpoint = np.linalg.norm(err[full, -1], axis=-1)
    out["endpoint_mean"] = float(endpoint.mean()) if endpoint.size else float("nan")
    out["endpoint_median"] = float(np.median(endpoint)) if endpoint.size else float("nan")
    p, t = pred[valid], true[valid]  # (M, D)
    t_norm = np.linalg.norm(t, axis=-1)
    moving = t_norm >= moving_threshold_ticks
    p_norm = np.linalg.norm(p[moving], axis=-1)
    cos = (p[moving] * t[moving]).sum(-1) / np.maximum(p_norm * t_norm[moving], 1e-12)
    cos = np.where(p_norm > 0, cos, 0.0)  # a zero prediction has no direction: cosine 0, not a success
    out["direction_accuracy"] = float((cos > 0).mean()) if cos.size else float("nan")
    out["mean_cosine"] = float(cos.mean()) if cos.size else float("nan")
    out["moving_steps"] = int(moving.sum())
    return out


def phase_metrics(phase_true: np.ndarray, phase_pred: np.ndarray) -> dict[str, float]:
    t, p = np.asarray(phase_true), np.asarray(phase_pred)
    ok = t == p

    def acc(m: np.ndarray) -> float:
        return float(ok[m].mean()) if m.any() else float("nan")

    return {
        "phase_accuracy_overall": acc(np.ones_like(ok)),
        "phase_accuracy_approach": acc(t == 0),
        "phase_accuracy_transport": acc(t == 1),
    }


def all_metrics(
    pred: np.ndarray,
    true: np.ndarray,
    valid: np.ndarray,
    phase_true: np.ndarray,
    phase_pred: np.ndarray,
    moving_threshold_ticks: float = MOVING_THRESHOLD_TICKS,
) -> dict[str, Any]:
    return (
        action_metrics(pred, true, valid, phase_true, moving_threshold_ticks)
        | phase_metrics(phase_true, phase_pred)
        | {"samples": int(len(phase_true))}
    )
