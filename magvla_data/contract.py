"""The names every layer shares: recorder, dataset builder, loader, runtime, metrics and the LeRobot plugins.

Define a literal of the contract here and import it; a test checks that no other module defines these names.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any

from magvla_data.errors import ConfigError


class Task(StrEnum):
    """The phantom's three channels, in increasing bend of the transport path."""

    A = "A"
    B = "B"
    C = "C"


ARMS = ("left", "right")
TASKS = tuple(t.value for t in Task)  # ("A", "B", "C"), plain strings (they go into JSON, YAML and MCAP)
TASK_HELP = f"Task: {', '.join(TASKS[:-1])} or {TASKS[-1]} (increasing bend of the transport path)."
CAMERA_FPS = 30.0  # the microscope camera, Hz
DATASET_FPS = 10  # the training timeline, Hz
RECORD_QUALITY = 85  # the JPEG quality the recorders store microscope frames with by default (--jpeg-quality)
STALL_S = 0.5  # a gap longer than this in the camera's frames, or in every stream at once, is a stall
IMAGE_KEY = "observation.images.microscope"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
STATE_NAMES = ["x_left", "y_left", "x_right", "y_right"]  # ticks
ACTION_NAMES = ["dx_left", "dy_left", "dx_right", "dy_right"]  # ticks per step: next state - state
# the same as the LeRobot robot and teleoperator plugins name them: LeRobot's tools keep a robot's scalar features
# only when named *.pos / *.vel (lerobot-rollout), so the state is x_left.pos (ticks), the action x_left.vel (ticks
# per control step: the delta above)
ROBOT_STATE_NAMES = [f"{n}.pos" for n in STATE_NAMES]
ROBOT_ACTION_NAMES = [f"{n}.vel" for n in STATE_NAMES]
SPLIT_FILE = "split.json"  # a dataset's map of every source episode to its split (build-dataset writes it)
HISTORY_ONLY_KEY = "history_only"  # 1 on rows kept only as the history of the samples after them (before a trim)


class RobotAction(StrEnum):
    """What the action of magvla's LeRobot robots, teleoperators and policy means (``--robot.action=...``)."""

    DELTA = "delta"  # x_left.vel, ...: ticks per control step (next state - state), as magvla datasets' action
    POSITION = "position"  # x_left.pos, ...: the arms' target position, ticks (as LeRobot's own arms send): sent
    # again, it holds the arms where they are, which LeRobot's dagger and return-to-start rely on


def robot_action_names(action: RobotAction | str) -> list[str]:
    """The action names of ``action``'s kind: ``ROBOT_ACTION_NAMES`` (delta) or ``ROBOT_STATE_NAMES`` (position)."""
    return list(ROBOT_STATE_NAMES if RobotAction(action) is RobotAction.POSITION else ROBOT_ACTION_NAMES)


def robot_action(action: RobotAction | str, state_ticks: Any, move_ticks: Any) -> dict[str, float]:
    """A move (4,) ticks from the arms' state (4,) ticks as an action of ``action``'s kind: the move itself
    (``x_left.vel``, ...; the state is not used, may be None), or the target it leads to (``x_left.pos``, ...:
    state + move)."""
    kind = RobotAction(action)
    values = [float(m) for m in move_ticks]
    if kind is RobotAction.POSITION:
        values = [float(s) + m for s, m in zip(state_ticks, values, strict=True)]
    return dict(zip(robot_action_names(kind), values, strict=True))


def action_error(action: object) -> str | None:
    """None for one of ``RobotAction``'s kinds; else why not: "must be one of delta, position, got 'x'"."""
    return None if action in set(RobotAction) else f"must be one of {', '.join(RobotAction)}, got {action!r}"


def task_error(task: object) -> str | None:
    """None for one of ``TASKS``; else why not, as every message says it: "must be one of A, B, C, got 'D'"."""
    return None if task in TASKS else f"must be one of {', '.join(TASKS)}, got {task!r}"


def check_task(task: object, field: str) -> None:
    """ConfigError "``field`` must be one of A, B, C, got ..." unless ``task`` is one of ``TASKS``."""
    if (why := task_error(task)) is not None:
        raise ConfigError(f"{field} {why}")
