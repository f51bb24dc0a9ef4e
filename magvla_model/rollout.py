"""Closed-loop rollouts of a trained policy on the simulated rig, with the policy's latency simulated.

Per trial: a fresh ``SimRig`` (task, seed: seeds from 10000 up are layouts no recorded episode used); physics at
240 Hz; every 0.1 s (a control step) the microscope frame and both arm positions go to ``PolicyController``'s
histories (the frame through the recorders' JPEG and the loader's resize). The loop is ``control.ControlLoop``,
the one the lab rig runs (``hw_rollout.py``), here on ``SimulatedTime``: inference and execution as an
asynchronous loop on a rig runs them:

    step t: observe ──► inference idle? start one ──► its chunk arrives at t + latency (physics time)
    arrival: the chunk joins the executor; off a step boundary, the arms get the step's new action at once
    every step: the executor's action for t (``Execution``: ensemble / newest / chunk) ──► SafetyLimits ──► arms
    no chunk covers t yet (the first inference, a chunk run out): the arms hold their targets

With ``latency_ms`` 0 this is the synchronous loop (each step's action from its own observation). The next
inference starts at the first step after the previous one ended, so at 200 ms one runs every other step. The
wall time of each inference is measured and reported (``inference_ms``) next to the simulated latency. Success is
the simulator's ground truth (``GroundTruth``): approach = robot engaged with the cargo, transport = cargo in the
goal region. A trial ends ``hold_s`` after transport or at ``max_duration_s``. A failed trial is classified
by the same ground truth (``TrialResult.failure``): ``never_engaged``, ``lost_contact`` (engaged, then apart from
the cargo at the end: a stall behind it) or ``in_contact`` (engaged and still touching it: too slow, or pushing
into a wall); each trial also reports how long after engaging it spent without contact.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from magvla_data.prompts import assign_prompt
from magvla_data.record.corrections import CorrectionRecorder
from magvla_data.rig.limits import SafetyLimits, arm_state_ticks
from magvla_data.sim.rig import TRANSPORT, SimRig, SimRigConfig
from magvla_model.control import ControlLoop, ControlStep, SimulatedTime
from magvla_model.policy import MagVLAPolicy
from magvla_model.rollout_config import RolloutConfig
from magvla_model.runtime import ChunkExecutor, PolicyController, state_envelope

FAILURES = ("never_engaged", "lost_contact", "in_contact")  # TrialResult.failure, in the summary's order


@dataclass
class TrialResult:
    task: str
    seed: int
    prompt: str
    approach_success: bool
    transport_success: bool
    approach_time_s: float | None
    transport_time_s: float | None
    duration_s: float
    steps: int
    clipped_steps: int  # control steps where the safety limits changed the policy's action
    takeover_s: float | None = None  # when the operator took over (--corrections), s
    trigger: str | None = None  # why (corrections.TRIGGERS)
    operator_success: bool | None = None  # whether the operator then finished
    intervention_episode: int | None = None  # its episode index in the corrections session
    contact_at_end: bool = False  # robot touching the cargo when the trial (or the policy's part) ended
    no_contact_after_engage_s: float = 0.0  # control-step time after the engagement without contact, s
    inference_ms: list[float] = field(default_factory=list, repr=False)  # wall time of each inference
    states_ticks: list[list[float]] = field(default_factory=list, repr=False)
    phase_transport_prob: list[float] = field(default_factory=list, repr=False)

    @property
    def failure(self) -> str | None:
        """None for a transport; else ``never_engaged``, ``lost_contact`` or ``in_contact`` (``FAILURES``), at
        the end of the trial or, with a takeover, of the policy's part of it."""
        if self.transport_success:
            return None
        if not self.approach_success:
            return "never_engaged"
        return "in_contact" if self.contact_at_end else "lost_contact"

    def to_dict(self, trajectory: bool = False) -> dict[str, Any]:
        d = asdict(self)
        d["failure"] = self.failure
        d["no_contact_after_engage_s"] = round(self.no_contact_after_engage_s, 3)
        d["inferences"] = len(d.pop("inference_ms"))
        if not trajectory:
            d.pop("states_ticks")
            d.pop("phase_transport_prob")
        return d


def limits_of(rig: SimRig) -> SafetyLimits:
    return SafetyLimits.of_mappings(rig.config.mapping)


class _SimControlRig:
    """The simulated rig as the control loop sees it: its manipulators, and each step's frame and state."""

    def __init__(self, rig: SimRig) -> None:
        self.rig, self.manipulators = rig, rig.manipulators
        self.um_per_tick = rig.config.manipulator.um_per_tick

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        state = arm_state_ticks(self.manipulators)  # (4,)
        return self.rig.render(), state


def run_trial(
    policy: MagVLAPolicy | Sequence[MagVLAPolicy],
    config: RolloutConfig,
    seed: int,
    on_frame: Callable[[np.ndarray, np.ndarray], None] | None = None,
    corrections: CorrectionRecorder | None = None,
) -> TrialResult:
    """One closed-loop trial; ``on_frame(frame_rgb, phase_prob)`` sees every control step's frame.

    With ``corrections`` the trial's streams go to its lead-in buffer, and when the takeover trigger fires the
    scripted operator finishes the trial and the takeover is recorded (``magvla_data/record/corrections.py``); the
    policy's success is what it reached before the takeover. Several policies are a seed ensemble (their chunks
    averaged, ``PolicyController``); the state envelope is then the first one's.
    """
    rig = SimRig(SimRigConfig(task=config.task, seed=seed))
    prompt = assign_prompt(config.task, f"rollout-{seed}", config.prompt_seed, split="test").text
    controller = PolicyController(policy, prompt, seed=seed, jpeg_quality=config.jpeg_quality)
    recording = corrections.trial(rig) if corrections is not None else None
    limits = limits_of(rig)
    if config.state_envelope_ticks is not None:
        limits = limits.within(*state_envelope(controller.policy.stats, config.state_envelope_ticks))
    dt = 1.0 / config.control_hz
    result = TrialResult(config.task, seed, prompt, False, False, None, None, 0.0, 0, 0)

    def done() -> bool:
        return rig.t_s >= config.max_duration_s or rig.ground_truth.held_in_goal(rig.t_s, config.hold_s)

    def on_step(step: ControlStep) -> str | None:
        gt = rig.ground_truth
        if gt.phase == TRANSPORT and not gt.contact:
            result.no_contact_after_engage_s += dt
        result.states_ticks.append(step.state_ticks.tolist())
        result.phase_transport_prob.append(float(controller.last_phase_prob[1]))
        if on_frame is not None:
            on_frame(step.frame_rgb, controller.last_phase_prob)
        hit = recording.check(step.state_ticks, step.clipped) if recording is not None else None
        if recording is None or hit is None:
            return None
        result.takeover_s, result.trigger = rig.t_s, hit[0]
        result.approach_success, result.approach_time_s = gt.approach_success, gt.approach_time_s  # the policy's
        result.duration_s, result.contact_at_end = rig.t_s, gt.contact
        result.intervention_episode, result.operator_success = recording.take_over(*hit, seed)
        return "takeover"

    def on_command(state: np.ndarray, targets: np.ndarray, _arms: list[int]) -> None:
        if recording is not None:
            recording.commanded(state, targets)

    loop = ControlLoop(
        controller,
        ChunkExecutor(config.execution, config.decay),
        limits,
        _SimControlRig(rig),
        SimulatedTime(rig, config.latency_ms, done, recording.after_step if recording is not None else None),
        config.control_hz,
        on_command=on_command,
        on_step=on_step,
    )
    ran = loop.run()
    result.steps, result.clipped_steps, result.inference_ms = ran.steps, ran.clipped_steps, ran.inference_ms
    if ran.ended_by == "takeover":
        return result
    gt = rig.ground_truth
    result.approach_success, result.transport_success = gt.approach_success, gt.transport_success
    result.approach_time_s, result.transport_time_s = gt.approach_time_s, gt.transport_time_s
    result.duration_s, result.contact_at_end = rig.t_s, gt.contact
    return result


def rollout(
    policy: MagVLAPolicy | Sequence[MagVLAPolicy],
    config: RolloutConfig,
    video_dir: Path | None = None,
    on_trial: Callable[[TrialResult], None] | None = None,
    corrections: CorrectionRecorder | None = None,
) -> dict[str, Any]:
    """``config.trials`` trials; returns per-trial results and the success rates (with ``corrections``, the
    takeovers too: each recorded as an intervention episode in the corrections session)."""
    trials = []
    for k in range(config.trials):
        seed = config.first_seed + k
        writer = None
        if video_dir is not None:
            from magvla_data.video import VideoWriter

            Path(video_dir).mkdir(parents=True, exist_ok=True)
            writer = VideoWriter(Path(video_dir) / f"rollout_{config.task}_{seed}.mp4", fps=config.control_hz)
        try:
            trial = run_trial(policy, config, seed, _video_sink(writer) if writer else None, corrections)
        finally:
            if writer is not None:
                writer.close()
        trials.append(trial)
        if on_trial is not None:
            on_trial(trial)
    return summarise(config, trials)


def _video_sink(writer: Any) -> Callable[[np.ndarray, np.ndarray], None]:
    def sink(frame: np.ndarray, _phase_prob: np.ndarray) -> None:
        writer.write(frame)

    return sink


def summarise(config: RolloutConfig, trials: list[TrialResult]) -> dict[str, Any]:
    n = len(trials)
    done = [t.transport_time_s for t in trials if t.transport_success and t.transport_time_s is not None]
    return {
        "task": config.task,
        "trials": n,
        "approach_success_rate": sum(t.approach_success for t in trials) / n,
        "transport_success_rate": sum(t.transport_success for t in trials) / n,
        "median_transport_time_s": float(np.median(done)) if done else None,
        "clipped_step_fraction": sum(t.clipped_steps for t in trials) / max(1, sum(t.steps for t in trials)),
        "latency_ms": config.latency_ms,
        "takeovers": sum(t.takeover_s is not None for t in trials),
        "failures": {kind: sum(t.failure == kind for t in trials) for kind in FAILURES},
        "inference_ms": _stats_ms([ms for t in trials for ms in t.inference_ms]),
        "config": asdict(config),
        "results": [t.to_dict() for t in trials],
    }


def _stats_ms(values: list[float]) -> dict[str, float | int]:
    """mean / p50 / p95 / max (ms) and the count of the measured inference times."""
    if not values:
        return {"count": 0}
    v = np.asarray(values)
    stats = {"mean": v.mean(), "p50": np.percentile(v, 50), "p95": np.percentile(v, 95), "max": v.max()}
    return {"count": len(values), **{k: round(float(x), 3) for k, x in stats.items()}}
