"""lerobot_env_magvla: the simulated rig as LeRobot's ``--env.type=magvla``, in process through LeRobot's own
factory and pre-processing, and ``lerobot-eval`` on it as docs/lerobot.md shows it (the policy a LeRobot ACT)."""

from __future__ import annotations

import json
import os
import shlex
import sys
from pathlib import Path

import numpy as np
import pytest

from magvla_data.contract import ACTION_KEY, IMAGE_KEY, STATE_KEY
from magvla_data.dataset.write import features
from magvla_data.errors import ConfigError
from magvla_data.sim.env import SimEnv, SimEnvConfig
from tests import zygote

DOC = Path(__file__).resolve().parents[2] / "docs" / "lerobot.md"
BIN = Path(sys.executable).parent


def _config(**kw):  # noqa: ANN003, ANN202
    from lerobot.envs.configs import EnvConfig
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    return EnvConfig.get_choice_class("magvla")(**kw)


def test_lerobot_makes_the_env_and_its_features_are_a_magvla_datasets() -> None:
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation

    cfg = _config(task="B", episode_length=3)
    policy_features = env_to_policy_features(cfg)
    dataset = features((960, 1280, 3))
    assert set(policy_features) == {IMAGE_KEY, STATE_KEY, ACTION_KEY}
    assert policy_features[IMAGE_KEY].shape == (3, *dataset[IMAGE_KEY]["shape"][:2])  # LeRobot's channel first
    assert list(policy_features[STATE_KEY].shape) == dataset[STATE_KEY]["shape"]
    assert list(policy_features[ACTION_KEY].shape) == dataset[ACTION_KEY]["shape"]

    vec = make_env(cfg, n_envs=1)["magvla"][0]
    obs, info = vec.reset(seed=[1000])
    assert info["layout_seed"][0] == 10_000  # lerobot-eval's default --seed 1000: magvla rollout's first layout
    sim = SimEnv(SimEnvConfig(task="B"))
    sim.reset(10_000)
    assert vec.call("task_description")[0] == sim.prompt  # the layout's prompt, as magvla rollout draws it
    batch = preprocess_observation(obs)
    assert batch[IMAGE_KEY].shape == (1, 3, 960, 1280) and batch[STATE_KEY].shape == (1, 4)
    ended = []
    for _ in range(3):
        obs, reward, terminated, truncated, info = vec.step(np.zeros((1, 4), dtype=np.float32))
        ended.append((bool(terminated[0]), bool(truncated[0])))
    assert ended == [(False, False), (False, False), (False, True)]  # 3 control steps, then the time is up
    assert reward[0] == 0.0
    vec.close()


def test_the_env_is_magvla_rollouts_sim_and_its_bad_options_are_named() -> None:
    from lerobot_env_magvla import MagvlaEnv

    cfg = _config(task="C", episode_length=4, jpeg_quality=0)
    env = MagvlaEnv(**cfg.gym_kwargs)
    obs, info = env.reset(seed=1003)
    sim = SimEnv(SimEnvConfig(task="C", max_duration_s=0.4, jpeg_quality=None))
    ref = sim.reset(10_003)
    assert env.task_description == sim.prompt and info["layout_seed"] == 10_003
    action = np.array([40.0, -25.0, 0.0, 30.0], dtype=np.float32)
    for _ in range(4):
        np.testing.assert_array_equal(obs["agent_pos"], ref.state_ticks)
        np.testing.assert_array_equal(obs["pixels"]["microscope"], ref.frame_rgb)
        obs, _, terminated, truncated, info = env.step(action)
        ref = sim.step(action)
    assert truncated and not terminated and sim.ended_by == "time"
    assert env.reset()[1]["layout_seed"] == 10_004  # no seed: the next layout
    # --env.action=position: each action a target, the same moves as the deltas from where the arms were observed
    targets = MagvlaEnv(**_config(task="C", episode_length=4, jpeg_quality=0, action="position").gym_kwargs)
    obs, _ = targets.reset(seed=1003)
    ref = sim.reset(10_003)
    for _ in range(4):
        np.testing.assert_array_equal(obs["agent_pos"], ref.state_ticks)
        obs, *_ = targets.step(obs["agent_pos"] + action)
        ref = sim.step(action)
    np.testing.assert_allclose(obs["agent_pos"], ref.state_ticks)
    for options, says in (
        ({"task": "D"}, "--env.task must be one of A, B, C, got 'D'"),
        ({"episode_length": 0}, "--env.episode_length must be >= 1 control steps"),
        ({"fps": 0}, "--env.fps must be >= 1 Hz"),
        ({"jpeg_quality": 101}, "--env.jpeg_quality must be in 1..100"),
        ({"hold_s": -1.0}, "--env.hold_s must be a finite number >= 0"),
        ({"action": "velocity"}, "--env.action must be one of delta, position"),
        ({"image_width": 0, "image_height": 120}, "--env.image_width/--env.image_height: width must be an even"),
        ({"image_width": 2560, "image_height": 1920}, "2560x1920 px is larger than the microscope's 1280x960"),
        ({"image_width": 160, "image_height": 9}, "height must be an even number of pixels >= 16, got 9"),
    ):
        with pytest.raises(ConfigError, match=says):
            _config(**options)


def test_smaller_frames_are_the_full_ones_resized_as_a_dataset_built_at_that_size_stores_them() -> None:
    """--env.image_width/--env.image_height: each observation (and render) is the full observation through
    ``frames.resize_frame`` (build-dataset --image-width's resize), and LeRobot's features have the size."""
    from lerobot.envs.utils import env_to_policy_features
    from lerobot_env_magvla import MagvlaEnv

    from magvla_data.frames import resize_frame

    small_cfg = _config(task="A", episode_length=3, image_width=160, image_height=120)
    assert env_to_policy_features(small_cfg)[IMAGE_KEY].shape == (3, 120, 160)
    small, full = MagvlaEnv(**small_cfg.gym_kwargs), MagvlaEnv(**_config(task="A", episode_length=3).gym_kwargs)
    assert small.observation_space["pixels"]["microscope"].shape == (120, 160, 3)
    pairs = [(small.reset(seed=1001)[0], full.reset(seed=1001)[0])]
    for _ in range(2):
        action = np.array([30.0, 10.0, -20.0, 0.0], dtype=np.float32)
        pairs.append((small.step(action)[0], full.step(action)[0]))
    for ours, theirs in pairs:
        np.testing.assert_array_equal(ours["agent_pos"], theirs["agent_pos"])
        np.testing.assert_array_equal(
            ours["pixels"]["microscope"], resize_frame(theirs["pixels"]["microscope"], 160, 120)
        )
    rendered = small.render()
    assert rendered is not None and rendered.shape == (120, 160, 3)


def _random_act_policy(path: Path) -> None:
    """A LeRobot ACT (random weights, no download) for the env's features, saved with its processors as
    lerobot-train saves one."""
    import torch
    from lerobot.envs.utils import env_to_policy_features
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(0)
    feats = env_to_policy_features(_config())
    cfg = ACTConfig(
        input_features={k: f for k, f in feats.items() if k != ACTION_KEY},
        output_features={ACTION_KEY: feats[ACTION_KEY]},
        pretrained_backbone_weights=None,
        chunk_size=10,
        n_action_steps=10,
        dim_model=64,
        dim_feedforward=128,
        n_encoder_layers=1,
        n_decoder_layers=1,
        device="cpu",
    )
    policy = ACTPolicy(cfg)
    stats = {
        STATE_KEY: {"mean": torch.zeros(4), "std": torch.full((4,), 1000.0)},
        ACTION_KEY: {"mean": torch.zeros(4), "std": torch.full((4,), 10.0)},
        IMAGE_KEY: {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.25)},
    }
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    policy.save_pretrained(path)
    pre.save_pretrained(path)
    post.save_pretrained(path)


def documented_evals() -> dict[str, list[str]]:
    """docs/lerobot.md's lerobot-eval commands as the docs test reads them, by the policy they score (the page's
    placeholder: ACT_POLICY, a LeRobot ACT; RUN/policy, Mag-VLA)."""
    from tests.test_docs import documented_commands

    shown: dict[str, list[str]] = {}
    for _, line in documented_commands(docs=[DOC]):
        if line.startswith(".venv/bin/lerobot-eval "):
            args = shlex.split(line)[1:]
            shown[next(a.split("=", 1)[1] for a in args if a.startswith("--policy.path="))] = args
    assert set(shown) == {"ACT_POLICY", "RUN/policy"}, shown
    return shown


def small_eval(args: list[str], policy: Path) -> list[str]:
    """A documented lerobot-eval at test size: two 0.3 s episodes, the policy at ``policy``."""
    small = {"--eval.n_episodes": "2", "--env.episode_length": "3", "--policy.path": str(policy)}
    flag = [a.split("=", 1)[0] for a in args]
    out = [f"{f}={small[f]}" if f in small else a for f, a in zip(flag, args, strict=True)]
    return out + [f"{k}={v}" for k, v in small.items() if k not in flag]


def check_eval_info(folder: Path, episodes: int) -> dict:
    info = json.loads((folder / "eval_info.json").read_text())
    overall = info["overall"]
    assert overall["n_episodes"] == episodes and 0.0 <= overall["pc_success"] <= 100.0, overall
    videos = sorted((folder / "videos").rglob("*.mp4"))  # lerobot-eval renders the episodes (the env's frames)
    assert videos and all(v.stat().st_size > 0 for v in videos), videos
    return info


@pytest.mark.slow
def test_lerobot_eval_scores_a_lerobot_policy_on_the_env_as_documented(tmp_path: Path) -> None:
    _random_act_policy(tmp_path / "ACT")
    args = small_eval(documented_evals()["ACT_POLICY"], tmp_path / "ACT")
    assert "--env.type=magvla" in args
    env = {**os.environ, "HF_LEROBOT_HOME": str(tmp_path / "lerobot_home")}  # forked from the plugin tests' zygote
    result = zygote.run(
        [str(BIN / "lerobot-eval"), *args], cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env
    )
    assert result.returncode == 0, result.stderr[-3000:]
    out = next(a.split("=", 1)[1] for a in args if a.startswith("--output_dir="))
    check_eval_info(tmp_path / out, 2)
