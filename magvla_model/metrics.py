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
"""

from __future__ import annotations

from typing import Any

import numpy as np

AXES = ("x_left", "y_left", "x_right", "y_right")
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
    for d, axis in enumerate(AXES[: pred.shape[2]]):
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


# -- tables in the paper's layout ------------------------------------------------------------------------------
TABLE_ROWS = (
    ("RMSE (overall) ↓", "rmse_overall", False),
    ("RMSE (approach) ↓", "rmse_approach", False),
    ("RMSE (transport) ↓", "rmse_transport", False),
    ("Endpoint mean ↓", "endpoint_mean", False),
    ("Endpoint median ↓", "endpoint_median", False),
    ("RMSE ($x_L$) ↓", "rmse_x_left", False),
    ("RMSE ($y_L$) ↓", "rmse_y_left", False),
    ("RMSE ($x_R$) ↓", "rmse_x_right", False),
    ("RMSE ($y_R$) ↓", "rmse_y_right", False),
)
PHASE_ROWS = (
    ("Phase Acc. (overall) ↑", "phase_accuracy_overall", True),
    ("Phase Acc. (approach) ↑", "phase_accuracy_approach", True),
    ("Phase Acc. (transport) ↑", "phase_accuracy_transport", True),
)
DIRECTION_ROWS = (
    ("Direction accuracy ↑", "direction_accuracy", True),
    ("Mean cosine ↑", "mean_cosine", True),
)


def markdown_table(results: dict[str, dict[str, Any]], phase: bool = True, direction: bool = True) -> str:
    """Runs side by side, rows as in the paper's Tables I / II; the best value of each row in bold."""
    names = list(results)
    lines = ["| Metric | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    blocks = [TABLE_ROWS] + ([DIRECTION_ROWS] if direction else []) + ([PHASE_ROWS] if phase else [])
    for rows in blocks:
        for label, key, higher_better in rows:
            values = [results[n].get(key, float("nan")) for n in names]
            finite = [v for v in values if v == v]
            best = (max(finite) if higher_better else min(finite)) if finite else None
            cells = []
            for v in values:
                pct = key.startswith("phase_") or key == "direction_accuracy"
                text = (
                    "n/a"
                    if v != v
                    else (
                        f"{100 * v:.2f}%" if pct else f"{v:.2f}" if "rmse" in key or "endpoint" in key else f"{v:.4f}"
                    )
                )
                cells.append(f"**{text}**" if best is not None and v == best and len(names) > 1 else text)
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def direction_chart(results: dict[str, dict[str, Any]], path: str, title: str = "Directional comparison") -> None:
    """Two bar panels (direction accuracy, mean cosine) per run, like the paper's Figs. 3 and 4."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    for ax, key, label in (
        (axes[0], "direction_accuracy", "Direction accuracy (%)"),
        (axes[1], "mean_cosine", "Mean cosine similarity"),
    ):
        vals = [results[n].get(key, float("nan")) * (100 if key == "direction_accuracy" else 1) for n in names]
        bars = ax.bar(names, vals, color=["#3b6ea8", "#d98c3f", "#5a9e5a", "#a05aa0", "#888888"][: len(names)])
        ax.bar_label(bars, fmt="%.2f", fontsize=8)
        ax.set_ylabel(label)
        ax.tick_params(axis="x", labelrotation=20, labelsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
