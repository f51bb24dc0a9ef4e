"""magvla's rigs as LeRobot robots (found by LeRobot's plugin discovery: this distribution's name starts with
``lerobot_robot_``).

    --robot.type=magvla_sim --robot.task=B --robot.seed=0     the simulated rig on the wall clock
    --robot.type=magvla_rig --robot.rig_config=rig.yaml       two Sensapex uMp and the microscope camera

Observation: ``x_left, y_left, x_right, y_right`` (ticks; LeRobot gathers them into ``observation.state``) and
``microscope`` (H, W, 3) RGB (``observation.images.microscope``). Action: ``dx_left, dy_left, dx_right, dy_right``,
ticks per step (a delta, like magvla datasets' ``action``), through the rig's workspace and speed limits; the
action returned by ``send_action`` is the one actually commanded.
"""

from lerobot_robot_magvla.config_magvla import MagvlaRigConfig, MagvlaSimConfig
from lerobot_robot_magvla.robots import MagvlaRig, MagvlaSim

__all__ = ["MagvlaRig", "MagvlaRigConfig", "MagvlaSim", "MagvlaSimConfig"]
