"""Mag-VLA as a LeRobot policy (found by LeRobot's plugin discovery: this distribution's name starts with
``lerobot_policy_``).

    lerobot-eval --env.type=magvla --env.task=B --policy.path=RUN/policy --eval.n_episodes=20 --eval.batch_size=1

A policy folder that ``magvla train`` saves (``RUN/policy``, ``RUN/checkpoints/step-N/policy``) is also a LeRobot
policy folder: its config.json carries ``"type": "magvla"`` and it holds LeRobot's processor files. Behind
LeRobot's ``PreTrainedPolicy`` interface run magvla's own pieces, not a second model: ``MagVLAPolicy`` loaded by
``MagVLAPolicy.from_pretrained``, ``PolicyController`` (the loader's resize, the 4-frame history, the frame-feature
cache, the prompt: the task description LeRobot passes) and ``ChunkExecutor`` (temporal ensembling, or
``--policy.execution=newest|chunk``). Training stays ``magvla train``.
"""

from typing import Any

from lerobot_policy_magvla.configuration_magvla import MagvlaConfig

__all__ = ["MagvlaConfig", "MagvlaPolicy"]


def __getattr__(name: str) -> Any:
    """``MagvlaPolicy`` on first use: LeRobot imports this plugin in every tool it starts (its plugin discovery),
    and the policy side (LeRobot's policies, torch's models) only where a policy runs, from ``modeling_magvla``."""
    if name == "MagvlaPolicy":
        from lerobot_policy_magvla.modeling_magvla import MagvlaPolicy

        return MagvlaPolicy
    raise AttributeError(name)
