"""Open-loop replay: a trained policy's chunks along one recorded episode, its metrics and a Rerun view.

Entities of the recording (timeline ``time``, s since the episode start):

    microscope                       the frames the policy saw (resized to its image size)
    trajectory/{left,right}/recorded the recorded arm path, ticks (static)
    trajectory/{left,right}/predicted  at each step, state + cumulative sum of the predicted chunk (5 steps)
    trajectory/{left,right}/actual     the recorded path over the same 5 steps
    action/{axis}/{predicted,recorded} first action of the chunk vs the recorded action, ticks per step
    phase/{label,predicted,p_transport}
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from magvla_data.contract import ARMS, STATE_NAMES
from magvla_data.errors import BadInput
from magvla_model.data import SplitData
from magvla_model.evaluate import Predictions, predict_split
from magvla_model.policy import MagVLAPolicy


def episode_rows(data: SplitData, episode: int) -> np.ndarray:
    if not (data.episode == episode).any():
        known = sorted(set(data.episode.tolist()))
        raise BadInput(f"{data.root}: no episode {episode} (episodes {known[0]}..{known[-1]})")
    return data.samples[data.episode[data.samples] == episode]  # its history-only rows are not predicted


def replay(policy: MagVLAPolicy, data: SplitData, episode: int) -> tuple[Predictions, dict[str, Any]]:
    rows = episode_rows(data, episode)
    pred = predict_split(policy, data, rows)
    return pred, pred.metrics() | {"episode": episode, "prompt": data.prompts[episode], "task": data.tasks[episode]}


def save_rerun(pred: Predictions, data: SplitData, path: Path, name: str = "magvla-replay") -> None:
    import rerun as rr
    import rerun.blueprint as rrb

    rec = rr.RecordingStream(name)
    blueprint = rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="microscope", name="microscope"),
            rrb.Vertical(
                rrb.Spatial2DView(origin="trajectory", name="predicted (orange) vs recorded (blue), ticks"),
                rrb.TimeSeriesView(origin="action", name="actions (ticks/step)"),
                rrb.TimeSeriesView(origin="phase", name="phase"),
            ),
            column_shares=[2, 3],
        ),
        collapse_panels=True,
    )
    with rec:
        rr.save(str(path), default_blueprint=blueprint)
        state = data.state[pred.rows]  # (N, 4)
        for a, arm in enumerate(ARMS):
            rr.log(
                f"trajectory/{arm}/recorded",
                rr.LineStrips2D([state[:, 2 * a : 2 * a + 2]], colors=[[80, 120, 200]]),
                static=True,
            )
        for k, row in enumerate(pred.rows):
            rr.set_time("time", duration=float(k) / 10.0)
            rr.log("microscope", rr.Image(np.asarray(data.frames[row])))
            s = data.state[row]
            cum_pred = s + np.vstack([np.zeros(4), np.cumsum(pred.pred[k], axis=0)])  # (K+1, 4)
            cum_true = s + np.vstack([np.zeros(4), np.cumsum(pred.true[k] * pred.valid[k][:, None], axis=0)])
            for a, arm in enumerate(ARMS):
                sl = slice(2 * a, 2 * a + 2)
                rr.log(f"trajectory/{arm}/predicted", rr.LineStrips2D([cum_pred[:, sl]], colors=[[230, 140, 40]]))
                rr.log(f"trajectory/{arm}/actual", rr.LineStrips2D([cum_true[:, sl]], colors=[[40, 160, 80]]))
            for d, axis in enumerate(STATE_NAMES):
                rr.log(f"action/{axis}/predicted", rr.Scalars(float(pred.pred[k, 0, d])))
                rr.log(f"action/{axis}/recorded", rr.Scalars(float(pred.true[k, 0, d])))
            rr.log("phase/label", rr.Scalars(float(pred.phase_true[k])))
            rr.log("phase/predicted", rr.Scalars(float(pred.phase_pred[k])))
            rr.log("phase/p_transport", rr.Scalars(float(pred.phase_prob[k, 1])))


def phase_timeline_plot(pred: Predictions, path: Path, title: str = "phase") -> None:
    """Label vs predicted phase and p(transport) over one episode (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(len(pred.rows)) / 10.0
    fig, ax = plt.subplots(figsize=(7, 2.6))
    ax.fill_between(t, 0, pred.phase_true, step="post", color="#9bb7d4", alpha=0.6, label="label (transport = 1)")
    ax.plot(t, pred.phase_prob[:, 1], color="#d98c3f", lw=1.5, label="p(transport), predicted")
    ax.step(t, pred.phase_pred, where="post", color="#333333", lw=1, ls="--", label="predicted phase")
    ax.set_xlabel("time (s)")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
