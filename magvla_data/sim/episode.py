"""Run one simulated episode with the scripted operator and summarise it.

``EpisodeRunner`` advances one physics step at a time: the simulation alone, with no rig around it (the operator
checks and the benchmarks run it); ``run_episode`` runs it to the end with optional callbacks. ``magvla record
--backend sim`` records the same physics step for step through the rig's own loop (``record/sim_recorder.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

from magvla_data.errors import BadInput
from magvla_data.rig.interfaces import CameraFrame
from magvla_data.rig.teleop import TeleopTick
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


class EpisodeRunner:
    """One episode of the simulated rig driven by the scripted operator, one physics step per ``advance``."""

    def __init__(
        self,
        config: SimRigConfig,
        style: OperatorStyle | None = None,
        max_duration_s: float = 60.0,
        hold_s: float = 0.5,
    ) -> None:
        if not math.isfinite(max_duration_s) or max_duration_s <= 0:
            raise BadInput(f"--max-duration must be a finite number of seconds > 0, got {max_duration_s!r}")
        self.rig = SimRig(config)
        self.style = style or style_for(config.seed)
        self.operator = ScriptedOperator(self.rig, config.seed, self.style)
        self.max_duration_s = max_duration_s
        self.hold_s = hold_s
        self.dt_control_s = self.rig.steps_per_control * self.rig.world.dt_s

    @property
    def done(self) -> bool:
        """The cargo has been in the goal for ``hold_s``, or time is up."""
        rig = self.rig
        return rig.t_s >= self.max_duration_s or rig.ground_truth.held_in_goal(rig.t_s, self.hold_s)

    def advance(self) -> TeleopTick | None:
        """One physics step, preceded by the operator and the teleop loop when a control tick is due.

        Returns what the teleop loop read and commanded on a control tick, else None. A lost device raises
        ``DeviceLostError`` after the teleop loop has stopped both manipulators.
        """
        tick = None
        if self.rig.control_due:
            self.operator.act(self.dt_control_s)
            tick = self.rig.teleop.tick(self.dt_control_s)
        self.rig.step()
        return tick

    def summary(self, frames: int | None = None) -> EpisodeSummary:
        rig, gt = self.rig, self.rig.ground_truth
        return EpisodeSummary(
            task=rig.config.task,
            seed=rig.config.seed,
            style=self.style.name,
            approach_success=gt.approach_success,
            transport_success=gt.transport_success,
            approach_time_s=gt.approach_time_s,
            transport_time_s=gt.transport_time_s,
            duration_s=rig.t_s,
            frames=frames if frames is not None else rig.steps // rig.steps_per_frame,
            physics_steps=rig.steps,
        )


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
    runner = EpisodeRunner(config, style, max_duration_s, hold_s)
    rig = runner.rig
    frames = 0
    while not runner.done:
        runner.advance()
        if on_step is not None:
            on_step(rig)
        if on_frame is not None and rig.frame_due:
            on_frame(rig.camera.read())
            frames += 1
    return runner.summary(frames if on_frame is not None else None)
