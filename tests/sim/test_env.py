"""magvla_data/sim/env.py: the simulated rig stepped one control period at a time (what lerobot-eval's magvla env
steps; tests/model/test_rollout.py checks it against magvla rollout step for step)."""

import numpy as np
import pytest

from magvla_data.errors import ConfigError
from magvla_data.sim.env import SimEnv, SimEnvConfig


def test_each_step_is_one_control_period_and_the_time_ends_the_episode() -> None:
    env = SimEnv(SimEnvConfig(task="A", max_duration_s=0.35))
    obs = env.reset(10_000)
    assert obs.frame_rgb.shape == (960, 1280, 3) and obs.frame_rgb.dtype == np.uint8
    assert obs.state_ticks.shape == (4,) and obs.state_ticks.dtype == np.float32
    start = obs.state_ticks.copy()
    times = []
    while env.ended_by is None:
        obs = env.step(np.array([20.0, 0.0, 0.0, -20.0]))
        times.append(env.rig.t_s)  # type: ignore[union-attr]
    assert times == pytest.approx([0.1, 0.2, 0.3, 0.35]) and env.ended_by == "time" and env.steps == 4
    moved = obs.state_ticks - start
    assert moved[0] > 0 and moved[3] < 0 and moved[1] == moved[2] == 0.0  # each arm where it was sent
    with pytest.raises(RuntimeError, match="the episode has ended"):
        env.step(np.zeros(4))


def test_the_cargo_held_in_the_goal_ends_the_episode_as_a_success() -> None:
    env = SimEnv(SimEnvConfig(task="B", hold_s=0.15))
    env.reset(10_001)
    gt = env.rig.ground_truth  # type: ignore[union-attr]
    gt.approach_success = gt.transport_success = True  # as if the cargo had entered the goal at 0.05 s
    gt.approach_time_s, gt.transport_time_s = 0.0, 0.05
    env.step(np.zeros(4))
    assert env.ended_by is None
    env.step(np.zeros(4))
    assert env.ended_by == "goal" and env.rig.t_s == pytest.approx(0.2)  # type: ignore[union-attr]
    assert env.transport_success and env.approach_success


def test_limits_clip_an_action_and_bad_actions_or_options_are_refused() -> None:
    env = SimEnv(SimEnvConfig(task="C"))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4))
    env.reset(10_002)
    env.step(np.array([1e6, 0.0, 0.0, 0.0]))  # far past the speed limit: clipped, and counted
    assert env.clipped_steps == 1
    with pytest.raises(ValueError, match="4 finite numbers"):
        env.step(np.array([np.nan, 0.0, 0.0, 0.0]))
    for options, says in (
        ({"task": "D"}, "task must be one of"),
        ({"control_hz": 0.0}, "control_hz"),
        ({"max_duration_s": float("inf")}, "max_duration_s"),
        ({"jpeg_quality": 0}, "jpeg_quality"),
    ):
        with pytest.raises(ConfigError, match=says):
            SimEnvConfig(**options)  # type: ignore[arg-type]
