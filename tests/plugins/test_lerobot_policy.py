"""lerobot_policy_magvla: a policy folder magvla train saved, loaded and run by LeRobot's own factory and eval
loop on the magvla env, choosing the actions magvla rollout chooses on the same layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from magvla_data.contract import ACTION_KEY, IMAGE_KEY, STATE_KEY
from magvla_model.evaluate import policy_dir


def _lerobot():  # noqa: ANN202
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()


def _load(path: Path, task: str, **env_options):  # noqa: ANN003, ANN202
    """(policy, preprocessor, postprocessor, env config) as lerobot-eval makes them for --policy.path=path."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.envs.configs import EnvConfig
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    _lerobot()
    env_cfg = EnvConfig.get_choice_class("magvla")(task=task, **env_options)
    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.pretrained_path = path
    policy = make_policy(cfg=cfg, env_cfg=env_cfg)
    overrides = {"device_processor": {"device": "cpu"}, "rename_observations_processor": {"rename_map": {}}}
    pre, post = make_pre_post_processors(policy_cfg=cfg, pretrained_path=path, preprocessor_overrides=overrides)
    return policy.eval(), pre, post, env_cfg


def test_a_saved_magvla_policy_folder_is_a_lerobot_policy_folder(tiny_run: Path) -> None:
    from lerobot_policy_magvla import MagvlaConfig, MagvlaPolicy

    from magvla_model.config import PolicyConfig
    from magvla_model.policy import MagVLAPolicy

    folder = policy_dir(tiny_run)
    saved = json.loads((folder / "config.json").read_text())
    assert saved["type"] == "magvla"
    assert {"policy_preprocessor.json", "policy_postprocessor.json"} <= {p.name for p in folder.iterdir()}
    from lerobot_policy_magvla.configuration_magvla import POLICY_FIELDS

    assert set(POLICY_FIELDS) == set(PolicyConfig.__dataclass_fields__) == set(saved) - {"type"}
    policy, _, _, _ = _load(folder, "A")
    assert isinstance(policy, MagvlaPolicy) and isinstance(policy.config, MagvlaConfig)
    assert policy.config.input_features.keys() == {IMAGE_KEY, STATE_KEY}
    assert policy.config.head == saved["head"]
    MagVLAPolicy.from_pretrained(folder)  # magvla still reads what it saved (the "type" key is LeRobot's)


def test_position_actions_are_the_observed_state_plus_the_deltas(tiny_run: Path) -> None:
    """``--policy.action=position`` (for a robot with ``--robot.action=position``): each step's target is the
    observed state plus the step's delta; a chunk's targets add its deltas up from the latest state."""
    import dataclasses

    import torch
    from lerobot_policy_magvla import MagvlaPolicy

    delta = MagvlaPolicy.from_pretrained(policy_dir(tiny_run))
    config = dataclasses.replace(delta.config, action="position")
    position = MagvlaPolicy.from_pretrained(policy_dir(tiny_run), config=config)
    rng = np.random.default_rng(0)
    for step in range(4):
        state = torch.tensor(rng.uniform(2000, 14000, (2, 4)), dtype=torch.float32)
        batch = {
            IMAGE_KEY: torch.rand(2, 3, 96, 128, generator=torch.Generator().manual_seed(step)),
            STATE_KEY: state,
            "task": ["push the cargo", "push the cargo"],
        }
        step_delta, step_target = delta.select_action(batch), position.select_action(batch)
        np.testing.assert_allclose(step_target.numpy(), (state + step_delta).numpy(), rtol=0, atol=1e-2)
    chunk_delta, chunk_target = delta.infer_chunk(), position.infer_chunk()  # (2, K, 4)
    expected = state[:, None, :] + torch.cumsum(chunk_delta, dim=1)
    np.testing.assert_allclose(chunk_target.numpy(), expected.numpy(), rtol=0, atol=1e-2)
    with pytest.raises(ValueError, match="--policy.action must be one of delta, position"):
        dataclasses.replace(delta.config, action="velocity")


@pytest.mark.slow
def test_lerobots_eval_loop_on_the_env_chooses_magvla_rollouts_actions(
    tiny_run: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """LeRobot's own rollout() (lerobot-eval's loop: its preprocessing, the env, select_action, the
    postprocessor) against magvla rollout's run_trial on layout 10000 of task B: the same actions, step for step."""
    from lerobot.envs.factory import make_env, make_env_pre_post_processors
    from lerobot.scripts.lerobot_eval import rollout as lerobot_rollout

    from magvla_model import rollout as magvla_rollout
    from magvla_model.policy import MagVLAPolicy
    from magvla_model.rollout_config import RolloutConfig

    chosen: list[np.ndarray] = []
    real = magvla_rollout.ChunkExecutor

    class Recorded(real):  # type: ignore[misc, valid-type]
        def action(self, t: int) -> np.ndarray | None:
            out = super().action(t)
            chosen.append(np.array(out))
            return out

    monkeypatch.setattr(magvla_rollout, "ChunkExecutor", Recorded)
    model = MagVLAPolicy.from_pretrained(policy_dir(tiny_run))
    trial = magvla_rollout.run_trial(model, RolloutConfig(task="B", trials=1, max_duration_s=2.0), seed=10_000)
    assert len(chosen) == trial.steps == 20

    policy, pre, post, env_cfg = _load(policy_dir(tiny_run), "B", episode_length=20)
    envs = make_env(env_cfg, n_envs=1)
    env = envs["magvla"][0]
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy.config)
    data = lerobot_rollout(env, policy, env_pre, env_post, pre, post, seeds=[1000])  # layout 9000 + 1000
    env.close()
    actions = data[ACTION_KEY][0].numpy()  # (steps, 4)
    assert actions.shape == (20, 4)
    np.testing.assert_allclose(actions, np.stack(chosen), rtol=1e-5, atol=1e-4)
    assert bool(data["success"][0].any()) == trial.transport_success


@pytest.mark.slow
def test_lerobot_eval_scores_a_magvla_run_as_documented(
    tiny_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """docs/lerobot.md's lerobot-eval of RUN/policy through lerobot-eval's own entry point (in this process: the
    ACT one in test_lerobot_env.py runs the console script)."""
    import sys

    from lerobot.scripts import lerobot_eval

    from tests.plugins.test_lerobot_env import check_eval_info, documented_evals, small_eval

    args = small_eval(documented_evals()["RUN/policy"], policy_dir(tiny_run))
    args = [a if not a.startswith("--output_dir=") else f"--output_dir={tmp_path / 'EVAL'}" for a in args]
    monkeypatch.setattr(sys, "argv", ["lerobot-eval", *args])
    monkeypatch.chdir(tmp_path)
    lerobot_eval.main()
    check_eval_info(tmp_path / "EVAL", 2)
