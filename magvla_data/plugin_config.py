"""Validation for the configs of magvla's LeRobot plugins, in the form LeRobot's command lines print in one line.

LeRobot's ``parser.wrap`` catches draccus' ``DecodingError`` and prints ``error: `robot.task`: ...`` (exit 1); a
``ValueError`` raised while a config dataclass is built is wrapped by draccus instead and ends as a 50-line
traceback. So the plugins' ``__post_init__`` raise ``PluginConfigError``, a ``DecodingError`` naming the option.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from draccus.utils import DecodingError

from magvla_data.contract import action_error, task_error
from magvla_data.errors import BadInput

__all__ = ["PluginConfigError", "check_action", "check_rig_config", "check_task"]


class PluginConfigError(DecodingError):
    """A plugin config field with a bad value; LeRobot's CLIs print it as ``error: `GROUP.FIELD`: message``."""

    def __init__(self, group: str, field: str, message: str) -> None:
        super().__init__((group, field), message)


def check_task(group: str, task: Any) -> None:
    if (why := task_error(task)) is not None:
        raise PluginConfigError(group, "task", why)


def check_action(group: str, action: Any) -> None:
    """``action`` names one of ``RobotAction``'s kinds (delta, position)."""
    if (why := action_error(action)) is not None:
        raise PluginConfigError(group, "action", why)


def check_positive(group: str, field: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
        raise PluginConfigError(group, field, f"must be a finite number > 0, got {value!r}")


def check_rig_config(group: str, path: Any) -> None:
    """The rig config file loads and validates (docs/hardware.md), before any device is opened."""
    from magvla_data.rig.config import load_rig_config

    try:
        load_rig_config(Path(str(path)))
    except BadInput as exc:
        raise PluginConfigError(group, "rig_config", str(exc)) from None
