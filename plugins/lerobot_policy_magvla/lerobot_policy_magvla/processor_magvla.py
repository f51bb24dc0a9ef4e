"""``make_magvla_pre_post_processors``: the processors LeRobot builds for ``--policy.type=magvla`` when it does
not load them from the policy folder (magvla's preprocessing lives in its ``PolicyController``)."""

from __future__ import annotations

from typing import Any

from magvla_model.lerobot_files import processors


def make_magvla_pre_post_processors(config: Any, dataset_stats: Any = None) -> tuple[Any, Any]:
    """A rename step (LeRobot's ``--rename_map``) and the device, each way; nothing is normalised here."""
    return processors(str(getattr(config, "device", None) or "cpu"))
