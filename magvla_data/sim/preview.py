"""One simulated episode rendered to an MP4 (``magvla sim preview``)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from magvla_data.contract import CAMERA_FPS
from magvla_data.sim.episode import EpisodeSummary, run_episode
from magvla_data.sim.operator import style_for
from magvla_data.sim.rig import SimRig, SimRigConfig
from magvla_data.video import VideoWriter


def run_preview(
    task: str,
    seed: int,
    out: Path,
    style: str | None = None,
    max_duration_s: float = 60.0,
    on_progress: Callable[[float], None] | None = None,
) -> EpisodeSummary:
    """Simulate one episode with the scripted operator and write its 30 Hz microscope video to ``out``."""
    config = SimRigConfig(task=task, seed=seed)
    operator_style = style_for(seed, style)

    def progress(rig: SimRig) -> None:
        if on_progress is not None and rig.steps % 240 == 0:
            on_progress(rig.t_s)

    with VideoWriter(out, fps=CAMERA_FPS) as video:
        summary = run_episode(
            config,
            operator_style,
            on_frame=lambda f: video.write(f.image),
            max_duration_s=max_duration_s,
            on_step=progress,
        )
    return summary
