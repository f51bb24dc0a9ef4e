"""magvla's simulated rig as a LeRobot env (found by LeRobot's plugin discovery: this distribution's name starts
with ``lerobot_env_``).

    lerobot-eval --env.type=magvla --env.task=B --policy.path=POLICY --eval.n_episodes=20 --eval.batch_size=1

Episodes are ``magvla rollout --backend sim``'s trials (``magvla_data/sim/env.py``): the same simulator, layouts,
limits and success rule. Episode i of lerobot-eval (seed ``--seed`` + i, 1000 by default) runs on layout
``seed_offset`` + that seed, so by default the episodes are layouts 10000, 10001, ...: the unseen evaluation
layouts of ``magvla rollout`` (``--first-seed 10000``). ``is_success`` is transport (the cargo held in the goal);
``info["approach_success"]`` says whether the robot engaged the cargo.

Observation: ``pixels.microscope`` (H, W, 3) uint8 RGB through the recorders' JPEG (LeRobot's
``observation.images.microscope``) and ``agent_pos`` x_left, y_left, x_right, y_right ticks
(``observation.state``), the features of a magvla dataset; action: dx_left, dy_left, dx_right, dy_right, ticks
per step (the datasets' ``action``), or with ``--env.action=position`` the target ticks (a policy trained on a
dataset recorded with position actions); the task description is the layout's prompt (one of the task's 70).
"""

from lerobot_env_magvla.env import MagvlaEnv, MagvlaEnvConfig

__all__ = ["MagvlaEnv", "MagvlaEnvConfig"]
