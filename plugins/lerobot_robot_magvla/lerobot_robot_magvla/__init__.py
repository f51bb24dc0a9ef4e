"""magvla's rigs as LeRobot robots (found by LeRobot's plugin discovery: this distribution's name starts with
``lerobot_robot_``).

    --robot.type=magvla_sim --robot.task=B --robot.seed=0     the simulated rig on the wall clock
    --robot.type=magvla_rig --robot.rig_config=rig.yaml       two Sensapex uMp and the microscope camera

Observation: ``x_left.pos, y_left.pos, x_right.pos, y_right.pos`` (ticks; LeRobot gathers them into
``observation.state``) and ``microscope`` (H, W, 3) RGB (``observation.images.microscope``). Action:
``x_left.vel, y_left.vel, x_right.vel, y_right.vel``, ticks per step (a delta, like magvla datasets' ``action``), or
with ``--robot.action=position`` ``x_left.pos, ...``, the target ticks (sent again, it holds the arms: LeRobot's
dagger pauses that way); either through the rig's workspace and speed limits; the action returned by
``send_action`` is the one actually commanded.
LeRobot's names (``*.pos``, ``*.vel``): the only scalar features its lerobot-rollout passes to a policy.
"""

from lerobot_robot_magvla.config_magvla import MagvlaRigConfig, MagvlaSimConfig
from lerobot_robot_magvla.robots import MagvlaRig, MagvlaSim

__all__ = ["MagvlaRig", "MagvlaRigConfig", "MagvlaSim", "MagvlaSimConfig"]
