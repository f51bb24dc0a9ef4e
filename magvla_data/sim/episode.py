"""Run one simulated episode with the scripted operator and summarise it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

from magvla_data.rig.interfaces import CameraFrame
from magvla_data.sim.operator import OperatorStyle, ScriptedOperator, style_for
from magvla_data.sim.rig import SimRig, SimRigConfig


@dataclass(frozen=True)
class EpisodeSummary:
    """Outcome of one episode (times in seconds of simulated time)."""

    task: str
    seed: int
    style: str
    approach_success: bool
    transport_success: bool
    approach_time_s: float | None
    transport_time_s: float | None
    duration_s: float
    frames: int
    physics_steps: int

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def run_episode(
    config: SimRigConfig,
    style: OperatorStyle | None = None,
    on_frame: Callable[[CameraFrame], None] | None = None,
    max_duration_s: float = 60.0,
    hold_s: float = 0.5,
    on_step: Callable[[SimRig], None] | None = None,
) -> EpisodeSummary:
    """Simulate until the cargo has been in the goal for ``hold_s`` or ``max_duration_s`` elapses.

    ``on_frame`` receives each 30 Hz camera frame (rendering happens only if it is given); ``on_step`` sees the
    rig after every physics step.
    """
    rig = SimRig(config)
    style = style or style_for(config.seed)
    operator = ScriptedOperator(rig, config.seed, style)
    dt_control = rig.steps_per_control * rig.world.dt_s
    frames = 0
    gt = rig.ground_truth
    while rig.t_s < max_duration_s:
        if rig.control_due:
            operator.act(dt_control)
            rig.teleop.tick(dt_control)
        rig.step()
        if on_step is not None:
            on_step(rig)
        if on_frame is not None and rig.frame_due:
            on_frame(rig.camera.read())
            frames += 1
        done_at = gt.success_time_s
        if done_at is not None and rig.t_s - done_at >= hold_s:
            break
    return EpisodeSummary(
        task=config.task,
        seed=config.seed,
        style=style.name,
        approach_success=gt.approach_success,
        transport_success=gt.transport_success,
        approach_time_s=gt.approach_time_s,
        transport_time_s=gt.transport_time_s,
        duration_s=rig.t_s,
        frames=frames if on_frame is not None else round(rig.t_s * 30.0),
        physics_steps=rig.steps,
    )
