"""The paper's tables and charts of the offline metrics (``metrics.py`` computes them): runs side by side.

markdown_table(results)        rows as in the paper's Tables I / II, the best value of each row in bold
direction_chart(results, png)  direction accuracy and mean cosine per run, like the paper's Figs. 3 and 4
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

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


def write_evaluation(results: dict[str, dict[str, Any]], out: Path) -> list[Path]:
    """The evaluation folder: the metrics of every run (JSON), the table, the direction chart; returns the files."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "metrics.json", out / "table.md", out / "direction.png"]
    files[0].write_text(json.dumps(results, indent=1))
    files[1].write_text(markdown_table(results) + "\n")
    direction_chart(results, str(files[2]))
    return files


def selection_table(selection: dict[str, Any]) -> str:
    """``magvla select``'s ranking as markdown: approach / transport per task, the means, best first."""
    tasks = list(selection["config"]["tasks"])
    head = "| candidate | " + " | ".join(f"{t}: approach / transport" for t in tasks) + " | mean transport |"
    lines = [head, "|---|" + "---|" * len(tasks) + "---:|"]
    for rank, c in enumerate(selection["candidates"]):
        rates = [c["tasks"][t] for t in tasks]
        cells = [f"{100 * r['approach_success_rate']:.0f}% / {100 * r['transport_success_rate']:.0f}%" for r in rates]
        name = f"**{c['name']}** (selected)" if rank == 0 else c["name"]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {100 * c['transport_success_rate']:.1f} % |")
    return "\n".join(lines)


def selection_chart(selection: dict[str, Any], path: Path) -> None:
    """Transport success per task (grouped bars) for every candidate, in ranked order, the selected one first."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks = list(selection["config"]["tasks"])
    cands = selection["candidates"]
    x = np.arange(len(cands))
    width = 0.8 / len(tasks)
    fig, ax = plt.subplots(figsize=(max(5.0, 0.9 * len(cands) + 2), 3.6))
    for k, (task, colour) in enumerate(zip(tasks, ["#3b6ea8", "#d98c3f", "#5a9e5a"], strict=False)):
        vals = [100 * c["tasks"][task]["transport_success_rate"] for c in cands]
        ax.bar(x + (k - (len(tasks) - 1) / 2) * width, vals, width, label=f"task {task}", color=colour)
    ax.plot(x, [100 * c["transport_success_rate"] for c in cands], "k_", markersize=18, mew=2, label="mean")
    ax.set_xticks(x, [c["name"] for c in cands], rotation=25, ha="right", fontsize=8)
    ax.set_ylabel("transport success (%)")
    ax.set_ylim(0, 105)
    n = selection["config"]["trials"]
    ax.set_title(f"closed-loop validation, {n} layouts a task from {selection['config']['first_seed']}")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.0, 0.5))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
