"""Corrections: when a rollout on the simulated rig goes wrong, the scripted operator takes over and finishes, and
the takeover is recorded as an intervention episode (``magvla_data/record/intervention.py``).

The trigger (``TakeoverTrigger``) watches, at every 10 Hz control step after ``min_policy_s``:

    stall                no progress for ``stall_s``: while approaching, the robot got no ``progress_um`` closer
                         to the cargo; while transporting, the cargo got no ``progress_um`` further along the
                         channel's centreline (what the operator watching the microscope sees; the phase is the
                         simulator's engagement, reset on each change)
    out_of_distribution  an arm's position is more than ``state_z`` standard deviations from the demonstrations'
                         mean on an axis (the train split's statistics saved with the policy)
    clipped              the safety limits changed the policy's action on ``clipped_steps`` steps in a row (it
                         asks for motion beyond the workspace or the speed limit)

A trial that succeeds before any of these is never taken over. At a takeover the policy's commands stop, the
haptic mappings restart from where the arms are (as re-clutching does), and ``ScriptedOperator`` drives both
hands through the same teleop loop recordings use, at 120 Hz, until the cargo has been in the goal for
``hold_s`` or ``operator_max_s`` has passed. The episode holds the last ``lead_in_s`` of the policy's control
before the takeover.

The DAgger-style loop (docs/evaluation.md, "Learning from corrections"):

    magvla rollout RUN --task A --corrections RAW2 --first-seed 20000 --trials 20
    magvla label-phases RAW2
    magvla build-dataset RAW RAW2 --out DS2        # interventions go to train; val/test stay the demonstrations'
    magvla train DS2 --out RUN2 ...; magvla rollout RUN2 --task A --trials 20  (unseen layouts 10000+)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from magvla_data.contract import ARMS
from magvla_data.errors import ConfigError
from magvla_data.jpeg import RECORD_QUALITY
from magvla_data.record.episode import EpisodeOrigin
from magvla_data.record.intervention import InterventionEpisode, Takeover
from magvla_data.record.session import Session, SessionError
from magvla_data.record.streams import LeadInBuffer, StreamLogger, ground_truth
from magvla_data.sim.operator import ScriptedOperator, style_for
from magvla_data.sim.rig import SimRig

FIRST_CORRECTION_SEED = 20_000  # correction rollouts use layouts away from the evaluation's 10000+
TRIGGERS = ("stall", "out_of_distribution", "clipped")


@dataclass(frozen=True)
class CorrectionConfig:
    """Takeovers during a simulated rollout and the intervention episodes they record.

    Args:
        out: Session folder (RAW2; created, or appended to) for corrections: sim: when the policy stalls, leaves
            the demonstrations' state range or keeps hitting the safety limits, the scripted operator takes over
            and finishes; hardware: pressing a Touch clutch hands that arm to the operator. Each takeover is
            recorded there as an intervention episode (docs/evaluation.md; None: no takeovers).
        stall_s: No progress for this long is a stall, s.
        progress_um: What counts as progress, um (robot towards the cargo, cargo along the channel).
        state_z: An arm further than this many standard deviations from the demonstrations' mean is out of
            distribution.
        clipped_steps: This many control steps in a row with the action clipped by the safety limits.
        min_policy_s: The policy has at least this long before a takeover, s.
        lead_in_s: Policy control recorded before the takeover, s.
        operator_max_s: Longest simulated takeover, s (the intervention episode then ends, a timeout).
        operator: Who corrects on the lab rig, recorded with its intervention episodes (the simulated rig's
            takeovers are the scripted operator's).
        style: Operator style of a simulated takeover (None: drawn from the trial's seed).
        hold_s: The takeover ends this long after the cargo reaches the goal, s.
    """

    out: Path | None = None
    stall_s: float = 4.0
    progress_um: float = 100.0
    state_z: float = 4.0
    clipped_steps: int = 10
    min_policy_s: float = 2.0
    lead_in_s: float = 1.0
    operator_max_s: float = 60.0
    operator: str = "unknown"
    style: str | None = None
    hold_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("stall_s", "progress_um", "state_z", "operator_max_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"CorrectionConfig.{name} must be a finite number > 0, got {value!r}")
        for name in ("min_policy_s", "lead_in_s", "hold_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"CorrectionConfig.{name} must be a finite number >= 0, got {value!r}")
        if self.clipped_steps < 1:
            raise ConfigError(f"CorrectionConfig.clipped_steps must be >= 1, got {self.clipped_steps!r}")
        if self.style is not None:
            style_for(0, self.style)


class TakeoverTrigger:
    """Decides, one control step at a time, whether the operator takes over (module docstring).

    Args:
        config: The thresholds.
        state_mean: (4,) the demonstrations' mean arm state, ticks.
        state_std: (4,) their standard deviation, ticks.
    """

    def __init__(self, config: CorrectionConfig, state_mean: np.ndarray, state_std: np.ndarray) -> None:
        self.config = config
        self.state_mean = np.asarray(state_mean, dtype=float)
        self.state_std = np.maximum(np.asarray(state_std, dtype=float), 1e-6)
        self._phase: int | None = None
        self._best = -math.inf
        self._best_t = 0.0
        self._clipped_run = 0

    def update(
        self, t_s: float, phase: int, progress_um: float, state_ticks: np.ndarray, clipped: bool
    ) -> tuple[str, str] | None:
        """This step's observation; returns (trigger, detail in words) when the operator should take over.

        ``progress_um`` grows as the task advances (minus the robot-cargo gap while approaching, the cargo's arc
        length while transporting); ``clipped`` whether the limits changed this step's action.
        """
        cfg = self.config
        if phase != self._phase:  # a new phase: its progress is measured from here
            self._phase, self._best, self._best_t = phase, progress_um, t_s
        elif progress_um >= self._best + cfg.progress_um:
            self._best, self._best_t = progress_um, t_s
        self._clipped_run = self._clipped_run + 1 if clipped else 0
        if t_s < cfg.min_policy_s:
            return None
        z = np.abs(np.asarray(state_ticks, dtype=float) - self.state_mean) / self.state_std
        if z.max() > cfg.state_z:
            axis = ("left x", "left y", "right x", "right y")[int(z.argmax())]
            return "out_of_distribution", f"{axis} is {z.max():.1f} std from the demonstrations' mean"
        if self._clipped_run >= cfg.clipped_steps:
            return "clipped", f"the safety limits clipped {self._clipped_run} actions in a row"
        if t_s - self._best_t >= cfg.stall_s:
            what = "the robot got no closer to the cargo" if phase == 0 else "the cargo moved no further"
            return "stall", f"{what} by {cfg.progress_um:g} um in {t_s - self._best_t:.1f} s"
        return None


def task_progress_um(rig: SimRig) -> float:
    """What the operator watches: minus the robot-to-cargo gap while approaching, the cargo's arc length along the
    channel's centreline while transporting, um."""
    if rig.ground_truth.phase == 0:
        return -float(rig.world.robot_cargo_gap_um())
    s_um, _ = rig.phantom.centreline.project(np.array(rig.world.cargo.position))
    return float(s_um)


class CorrectionRecorder:
    """The corrections session of one rollout (its lock held until ``close``); ``trial`` per trial.

    Args:
        config: Trigger, lead-in and operator settings.
        policy_name: What was in control (recorded with each takeover).
        state_mean: (4,) the demonstrations' mean arm state, ticks (the policy's saved statistics).
        state_std: (4,) their standard deviation, ticks.
        jpeg_quality: Quality of the stored frames (the recorders').
    """

    def __init__(
        self,
        config: CorrectionConfig,
        policy_name: str,
        state_mean: np.ndarray,
        state_std: np.ndarray,
        jpeg_quality: int = RECORD_QUALITY,
    ) -> None:
        self.config = config
        self.policy_name = policy_name
        self.state_mean, self.state_std = state_mean, state_std
        self.jpeg_quality = jpeg_quality
        if config.out is None:
            raise ValueError("CorrectionRecorder: config.out names no corrections session")
        self.session = Session.open(Path(config.out), backend="sim", owner="magvla rollout --corrections")
        if self.session.backend != "sim":
            self.session.close()
            raise SessionError(
                f"{config.out}: a {self.session.backend} session; simulated corrections go into a sim session"
            )

    def trial(self, rig: SimRig) -> TrialRecording:
        return TrialRecording(self, rig)

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> CorrectionRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TrialRecording:
    """One trial's side of the corrections: the lead-in buffer, the trigger, and the takeover when it comes."""

    def __init__(self, recorder: CorrectionRecorder, rig: SimRig) -> None:
        self.recorder = recorder
        self.rig = rig
        self.config = recorder.config
        self.buffer = LeadInBuffer(self.config.lead_in_s)
        self.streams = StreamLogger(rig.manipulators, rig.haptics, restamp=True)
        self.trigger = TakeoverTrigger(self.config, recorder.state_mean, recorder.state_std)
        self.camera = rig.extra_camera()  # the policy's frames stay what they are without recording

    def after_step(self) -> None:
        """Record what the rig published in the physics step just taken (states, ground truth, a frame when due)."""
        rig = self.rig
        host = rig.clock.now_ns
        self.streams.reports(self.buffer, host)
        ground_truth(self.buffer, rig, host)
        if rig.frame_due:
            self.buffer.frame(self.camera.read())

    def commanded(self, state_ticks: np.ndarray, targets_ticks: np.ndarray) -> None:
        self.streams.policy_commands(self.buffer, state_ticks, targets_ticks, self.rig.clock.now_ns)

    def check(self, state_ticks: np.ndarray, clipped: bool) -> tuple[str, str] | None:
        rig = self.rig
        if rig.ground_truth.transport_success:
            return None
        return self.trigger.update(rig.t_s, rig.ground_truth.phase, task_progress_um(rig), state_ticks, clipped)

    def take_over(self, trigger: str, detail: str, seed: int) -> tuple[int, bool]:
        """The scripted operator finishes from the current state; returns (episode index, whether it succeeded)."""
        rig, cfg = self.rig, self.config
        style = style_for(seed, cfg.style)
        takeover = Takeover(rig.clock.now_ns, trigger, detail, ARMS, self.recorder.policy_name)
        origin = EpisodeOrigin.simulated(rig.config, f"scripted:{style.name}", rig.clock.now_ns)
        episode = InterventionEpisode(
            self.recorder.session, self.buffer, takeover, origin, self.recorder.jpeg_quality, True, seed
        )
        try:
            rig.restart_teleop()  # the hands take the arms from where the policy left them
            operator = ScriptedOperator(rig, seed, style)
            dt_control = rig.steps_per_control * rig.world.dt_s
            end_s = rig.t_s + cfg.operator_max_s
            while True:
                tick = None
                if rig.control_due:
                    operator.act(dt_control)
                    tick = rig.teleop.tick(dt_control)
                rig.step()
                host = rig.clock.now_ns
                if tick is not None:
                    self.streams.teleop(episode.sink, tick, host)
                self.streams.reports(episode.sink, host)
                ground_truth(episode.sink, rig, host)
                if rig.frame_due:
                    episode.sink.frame(self.camera.read())
                if rig.t_s >= end_s or rig.ground_truth.held_in_goal(rig.t_s, cfg.hold_s):
                    break
        except BaseException:
            episode.abandon()
            raise
        gt = rig.ground_truth
        status, reason = "complete", None
        if not gt.transport_success:
            status, reason = "timeout", f"the operator had not finished after {cfg.operator_max_s:g} s"
        summary = {
            "task": rig.config.task,
            "seed": seed,
            "style": style.name,
            "approach_success": gt.approach_success,
            "transport_success": gt.transport_success,
            "approach_time_s": gt.approach_time_s,
            "transport_time_s": gt.transport_time_s,
            "duration_s": (rig.clock.now_ns - episode.start_ns) / 1e9,
            "frames": episode.writer.frames,
            "physics_steps": rig.steps,
        }
        entry = episode.finish(status, reason, rig.clock.now_ns, summary=summary)
        return entry.index, gt.transport_success
