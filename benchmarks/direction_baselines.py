"""How far motion alone gets: image-free predictors of the action chunk scored with the paper's metrics.

    python benchmarks/direction_baselines.py DS/val [--json]

For every sample of a dataset split (each step t with its 5-step chunk a_t..a_t+4, the chunk cut at the
episode's end as the loader cuts it), a predictor that sees no image:
- ``zero``: no motion (every cosine 0: no direction);
- ``last step``: the arms' last displacement a_{t-1} (= s_t - s_{t-1}: what the state history holds), held for
  the whole chunk;
- ``mean of the split``: the train-free constant, the split's mean action;
and, as an upper reference that sees the future, the recorded chunk smoothed over 3 steps (what per-step noise
alone costs). Scored by ``magvla_model.metrics.action_metrics`` (RMSE in ticks, direction accuracy over moving
steps, mean cosine). docs/results.md ("A motion token for the decoder") uses it on the paper-scale session.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from magvla_data.contract import ACTION_KEY, HISTORY_ONLY_KEY
from magvla_model.metrics import action_metrics

CHUNK = 5


def baselines(split: Path) -> dict[str, dict[str, float]]:
    paths = sorted((split / "data").rglob("*.parquet"))
    frames = pd.concat([pd.read_parquet(p) for p in paths], ignore_index=True)
    preds: dict[str, list[np.ndarray]] = {"zero": [], "last step": [], "mean of the split": [], "smoothed truth": []}
    trues, valids, phases = [], [], []
    history = np.zeros(len(frames), dtype=bool)  # built before the column: every row a sample
    if HISTORY_ONLY_KEY in frames:
        history = np.stack(frames[HISTORY_ONLY_KEY].to_numpy()).reshape(-1) == 1
    mean = np.stack(frames[ACTION_KEY].to_numpy()[~history]).astype(np.float64).mean(0)
    for _, episode in frames.groupby("episode_index"):
        a = np.stack(episode[ACTION_KEY].to_numpy()).astype(np.float64)  # (T, 4) ticks per step
        phase = episode["phase"].to_numpy().reshape(-1)
        only = history[episode.index.to_numpy()]  # history, never a sample
        padded = np.concatenate([a, np.zeros((CHUNK, a.shape[1]))])
        for t in range(1, len(a)):
            if only[t]:
                continue
            trues.append(padded[t : t + CHUNK])
            valids.append(np.arange(t, t + CHUNK) < len(a))
            phases.append(phase[t])
            preds["zero"].append(np.zeros((CHUNK, a.shape[1])))
            preds["last step"].append(np.repeat(a[t - 1][None], CHUNK, 0))
            preds["mean of the split"].append(np.repeat(mean[None], CHUNK, 0))
            window = [
                a[max(0, i - 1) : i + 2].mean(0) if i < len(a) else np.zeros(a.shape[1]) for i in range(t, t + CHUNK)
            ]
            preds["smoothed truth"].append(np.array(window))
    true, valid, phase_true = np.array(trues), np.array(valids), np.array(phases)
    out = {}
    for name, chunks in preds.items():
        m = action_metrics(np.array(chunks), true, valid, phase_true)
        out[name] = {k: round(m[k], 4) for k in ("rmse_overall", "direction_accuracy", "mean_cosine")}
        out[name]["moving_steps"] = m["moving_steps"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("split", type=Path, help="a dataset split folder, e.g. DS/val")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = baselines(args.split)
    if args.json:
        print(json.dumps(result))
        return
    print("| predictor (no image) | RMSE (ticks) | direction accuracy | mean cosine |")
    print("|---|---:|---:|---:|")
    for name, m in result.items():
        print(f"| {name} | {m['rmse_overall']:.1f} | {100 * m['direction_accuracy']:.1f}% | {m['mean_cosine']:.3f} |")


if __name__ == "__main__":
    main()
