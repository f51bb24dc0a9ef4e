"""Closed loop on the simulated rig, open-loop replay, and the hardware loop's dead man against fakes."""

import json
import time
from pathlib import Path

import numpy as np
import pytest

from magvla_data.rig.interfaces import DeviceLostError
from magvla_data.rig.limits import ArmLimits, SafetyLimits
from magvla_model.data import SplitData
from magvla_model.evaluate import policy_dir
from magvla_model.hw_rollout import control_loop
from magvla_model.policy import MagVLAPolicy
from magvla_model.replay import phase_timeline_plot, replay, save_rerun
from magvla_model.rollout import rollout, run_trial
from magvla_model.rollout_config import RolloutConfig
from magvla_model.runtime import PolicyController


@pytest.fixture(scope="module")
def policy(tiny_run: Path) -> MagVLAPolicy:
    return MagVLAPolicy.from_pretrained(policy_dir(tiny_run))


def test_short_rollout_reports_success_rates_and_respects_the_limits(policy: MagVLAPolicy, tmp_path: Path) -> None:
    cfg = RolloutConfig(task="A", trials=2, max_duration_s=3.0)
    summary = rollout(policy, cfg, video_dir=tmp_path / "videos")
    assert summary["trials"] == 2
    assert 0.0 <= summary["approach_success_rate"] <= 1.0 and 0.0 <= summary["transport_success_rate"] <= 1.0
    assert [r["seed"] for r in summary["results"]] == [10_000, 10_001]
    assert all(r["steps"] == 30 for r in summary["results"])  # 10 Hz for 3 s
    assert sorted(p.name for p in (tmp_path / "videos").iterdir()) == ["rollout_A_10000.mp4", "rollout_A_10001.mp4"]
    json.dumps(summary)  # machine-readable


def test_policy_actions_pass_the_safety_limits(policy: MagVLAPolicy, monkeypatch: pytest.MonkeyPatch) -> None:
    from magvla_model import rollout as rollout_module

    real = rollout_module.limits_of
    monkeypatch.setattr(rollout_module, "limits_of", lambda rig: SafetyLimits((ArmLimits(max_speed_ticks_s=1.0),) * 2))
    trial = run_trial(policy, RolloutConfig(task="B", trials=1, max_duration_s=2.0), seed=10_000)
    steps = np.array(trial.states_ticks)
    # 1 tick/s allows 0.1 tick per step: the arms barely move and every step was clipped
    assert np.abs(np.diff(steps, axis=0)).max() < 1.0 and trial.clipped_steps == trial.steps
    monkeypatch.setattr(rollout_module, "limits_of", real)


def test_the_state_envelope_keeps_the_arms_in_the_demonstrations_range(
    policy: MagVLAPolicy, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A policy whose train range is a 40-tick box around where the trial starts: with --state-envelope 0 the
    arms stay in it (the free trial leaves it), and the steps it cut count as clipped."""
    from dataclasses import replace

    from magvla_data.sim.rig import SimRig, SimRigConfig

    cfg = RolloutConfig(task="B", trials=1, max_duration_s=2.0)
    free = np.array(run_trial(policy, cfg, seed=10_000).states_ticks)
    rig = SimRig(SimRigConfig(task="B", seed=10_000))
    start = np.concatenate([m.read().position_ticks[:2] for m in rig.manipulators])
    assert np.abs(free - start).max() > 40  # without the envelope the arms leave the box
    box = replace(policy.stats, state_min=(start - 20).tolist(), state_max=(start + 20).tolist())
    monkeypatch.setattr(policy, "stats", box)  # the same policy with another train range in its stats.json
    trial = run_trial(policy, replace(cfg, state_envelope_ticks=0.0), seed=10_000)
    states = np.array(trial.states_ticks)
    assert (states >= start - 20 - 1e-3).all() and (states <= start + 20 + 1e-3).all()
    assert trial.clipped_steps > 0
    with pytest.raises(ValueError, match="must be >= 0 ticks"):
        RolloutConfig(state_envelope_ticks=-1.0)


def test_replay_gives_episode_metrics_a_rerun_file_and_a_plot(policy: MagVLAPolicy, sim_ds: Path, tmp_path: Path):
    from rerun.experimental import RrdReader

    data = SplitData(sim_ds / "test", policy.config.backbone.image_size)
    pred, metrics = replay(policy, data, 0)
    assert metrics["samples"] == len(data) and metrics["episode"] == 0
    assert {"rmse_overall", "endpoint_mean", "direction_accuracy", "phase_accuracy_overall"} <= set(metrics)
    save_rerun(pred, data, tmp_path / "replay.rrd")
    paths = set(RrdReader(str(tmp_path / "replay.rrd")).store().schema().entity_paths())
    assert {"/trajectory/left/predicted", "/trajectory/right/recorded", "/action/x_left/predicted"} <= paths
    phase_timeline_plot(pred, tmp_path / "phase.png")
    assert (tmp_path / "phase.png").read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="no episode 7"):
        replay(policy, data, 7)


class FakeArm:
    def __init__(self, x: float, lose_after: int | None = None) -> None:
        self.position = np.array([x, 5000.0, 5000.0])
        self.moves: list[np.ndarray] = []
        self.stops = 0
        self.reads = 0
        self.lose_after = lose_after

    def read(self):  # noqa: ANN201
        self.reads += 1
        if self.lose_after is not None and self.reads > self.lose_after:
            raise DeviceLostError("left_manipulator: no reply")
        return type("S", (), {"position_ticks": self.position})()

    def move_absolute(self, position_ticks: np.ndarray, speed_um_s: float) -> None:
        self.moves.append(np.asarray(position_ticks))

    def stop(self) -> None:
        self.stops += 1


class FakeCamera:
    name = "microscope"

    def read(self):  # noqa: ANN201
        time.sleep(0.005)  # read on the camera's own thread: a real camera blocks until its next frame
        return type("F", (), {"image": np.zeros((960, 1280, 3), np.uint8)})()


class ScriptedKeys:
    def __init__(self, keys_per_step: list[list[str]]) -> None:
        self.steps, self.k = keys_per_step, -1
        self.pending: list[str] = []

    def poll(self) -> str | None:
        if not self.pending:
            self.k += 1
            self.pending = list(self.steps[self.k]) + [None] if self.k < len(self.steps) else [None]  # type: ignore[list-item]
        return self.pending.pop(0)


def _loop(policy: MagVLAPolicy, keys: ScriptedKeys, arms: list[FakeArm], steps: int):  # noqa: ANN202
    t = [0]

    def clock_ns() -> int:
        return t[0]

    def sleep(s: float) -> None:
        t[0] += 100_000_000

    return control_loop(
        arms,
        FakeCamera(),
        PolicyController(policy, "go"),
        SafetyLimits(),
        keys,  # type: ignore[arg-type]
        max_duration_s=steps * 0.1 - 1e-9,
        clock_ns=clock_ns,
        sleep=sleep,
    )


def test_hardware_loop_moves_only_while_the_dead_man_key_is_held(policy: MagVLAPolicy) -> None:
    arms = [FakeArm(4000.0), FakeArm(6000.0)]
    keys = ScriptedKeys([[], [" "], [" "], [], [], [], [" "]])  # held at steps 1-2, released, again at 6
    result = _loop(policy, keys, arms, 8)
    assert result.ended_by == "time" and result.steps == 8
    # commanded at 1, 2 and 3, 4 (within the 0.25 s timeout), stopped at 5, commanded at 6, 7, stopped at the end
    assert result.commanded_steps == 6 and len(arms[0].moves) == 6
    assert arms[0].stops == 2 and arms[1].stops == 2


def test_hardware_loop_emergency_stop_and_lost_device(policy: MagVLAPolicy) -> None:
    arms = [FakeArm(4000.0), FakeArm(6000.0)]
    result = _loop(policy, ScriptedKeys([[" "], [" "], ["q"]]), arms, 10)
    assert result.ended_by == "emergency_stop" and result.steps == 2 and arms[0].stops == 1
    arms = [FakeArm(4000.0, lose_after=3), FakeArm(6000.0)]
    result = _loop(policy, ScriptedKeys([[" "]] * 10), arms, 10)
    assert result.ended_by == "device_lost" and "no reply" in result.reason and arms[1].stops == 1


@pytest.mark.parametrize(
    ("execution", "latency_ms", "inferences", "first_moved"),
    [
        ("ensemble", 0, 20, 1),  # every step infers, and its own action moves the arms at once
        ("ensemble", 50, 20, 1),  # the first chunk lands mid-step 0: the arms move from 50 ms on
        ("ensemble", 100, 20, 2),  # it lands at step 1, so the state of step 1 is still the start
        ("ensemble", 200, 10, 3),  # one inference per 2 steps; the first result lands at step 2
        ("newest", 100, 20, 2),
        ("chunk", 0, 4, 1),  # 5-step chunks: steps 0, 5, 10, 15
        ("chunk", 200, 7, 3),  # the next starts 2 steps before the chunk runs out: 0, 3, 6, ..., 18
    ],
)
def test_latency_delays_each_action_and_spaces_the_inferences(
    policy: MagVLAPolicy, execution: str, latency_ms: float, inferences: int, first_moved: int
) -> None:
    config = RolloutConfig(task="A", trials=1, max_duration_s=2.0, execution=execution, latency_ms=latency_ms)  # type: ignore[arg-type]
    trial = run_trial(policy, config, seed=10_000)
    assert trial.steps == 20 and len(trial.inference_ms) == inferences
    states = np.array(trial.states_ticks)
    moved = np.flatnonzero(np.abs(states - states[0]).max(axis=1) > 0)
    assert moved[0] == first_moved  # the first observed state after the first action took effect


def test_the_summary_reports_the_latency_and_the_measured_inference_time(policy: MagVLAPolicy) -> None:
    summary = rollout(policy, RolloutConfig(task="B", trials=1, max_duration_s=1.0, latency_ms=100))
    assert summary["latency_ms"] == 100
    timing = summary["inference_ms"]
    assert timing["count"] == 10 and 0 < timing["p50"] <= timing["p95"] <= timing["max"]
    assert summary["results"][0]["inferences"] == 10
    with pytest.raises(ValueError, match="latency-ms"):
        RolloutConfig(latency_ms=-5)


@pytest.mark.parametrize(
    ("contact_until_s", "failure", "apart_s"), [(1.0, "lost_contact", 1.0), (None, "in_contact", 0.0)]
)
def test_a_failed_trial_says_whether_it_lost_the_cargo_or_kept_pushing(
    policy: MagVLAPolicy, monkeypatch: pytest.MonkeyPatch, contact_until_s: float | None, failure: str, apart_s: float
) -> None:
    """The simulator's ground truth forced at its narrowest point: engaged at 0.5 s, in contact until
    ``contact_until_s`` (None: to the end); the 2 s trial fails and is classified by where the robot ended."""
    from magvla_data.sim import rig as rig_module

    real = rig_module.GroundTruth.update

    def update(self, t_s, contact, cargo_xy_um, cargo_in_goal):  # type: ignore[no-untyped-def]
        real(self, t_s, contact, cargo_xy_um, False)
        if t_s >= 0.5:
            self.phase, self.approach_success = rig_module.TRANSPORT, True
            self.approach_time_s = self.approach_time_s or t_s
            self.contact = contact_until_s is None or t_s < contact_until_s

    monkeypatch.setattr(rig_module.GroundTruth, "update", update)
    summary = rollout(policy, RolloutConfig(task="C", trials=1, max_duration_s=2.0))
    trial = summary["results"][0]
    assert trial["approach_success"] and not trial["transport_success"]
    assert trial["failure"] == failure and trial["contact_at_end"] == (contact_until_s is None)
    assert trial["no_contact_after_engage_s"] == pytest.approx(apart_s, abs=0.1 + 1e-9)  # one control step
    assert summary["failures"] == {"never_engaged": 0, "lost_contact": 0, "in_contact": 0} | {failure: 1}


def test_a_trial_that_never_engages_is_classified_so(policy: MagVLAPolicy) -> None:
    summary = rollout(policy, RolloutConfig(task="A", trials=1, max_duration_s=1.0))
    trial = summary["results"][0]
    assert not trial["approach_success"]  # 1 s of an untrained policy does not reach the cargo
    assert trial["failure"] == "never_engaged" and trial["no_contact_after_engage_s"] == 0.0
    assert summary["failures"]["never_engaged"] == 1


def test_the_stepped_sim_env_replays_a_rollout_step_for_step(
    policy: MagVLAPolicy, monkeypatch: pytest.MonkeyPatch
) -> None:
    """magvla_data/sim/env.py (what lerobot-eval's magvla env steps) has magvla rollout's layouts, timing, limits
    and success rule: the commands a rollout sent, given to the env as actions, give the same states."""
    from magvla_data.rig import limits
    from magvla_data.sim.env import SimEnv, SimEnvConfig

    sent: list[tuple[np.ndarray, np.ndarray]] = []
    real = limits.command_arms

    def recorded(manipulators, state, targets, dt_s, um_per_tick) -> None:  # noqa: ANN001
        sent.append((np.array(state, dtype=float), np.array(targets, dtype=float)))
        real(manipulators, state, targets, dt_s, um_per_tick)

    with monkeypatch.context() as m:  # the rollout's commands (the env steps through the same function below)
        m.setattr(limits, "command_arms", recorded)
        trial = run_trial(policy, RolloutConfig(task="B", trials=1, max_duration_s=2.0, jpeg_quality=None), seed=10_000)
    assert len(sent) == trial.steps == 20

    env = SimEnv(SimEnvConfig(task="B", max_duration_s=2.0, jpeg_quality=None))
    obs = env.reset(10_000)
    assert env.prompt == trial.prompt
    for (state, targets), logged in zip(sent, trial.states_ticks, strict=True):
        np.testing.assert_allclose(obs.state_ticks, state, atol=1e-3)
        np.testing.assert_allclose(state, logged)
        assert env.ended_by is None
        obs = env.step(targets.reshape(-1) - state)
    assert env.ended_by == "time" and env.steps == 20
    assert (env.approach_success, env.transport_success) == (trial.approach_success, trial.transport_success)
    assert env.clipped_steps == trial.clipped_steps
