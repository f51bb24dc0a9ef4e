"""magvla's operators as LeRobot teleoperators (found by LeRobot's plugin discovery: this distribution's name
starts with ``lerobot_teleoperator_``).

    --teleop.type=magvla_scripted                          the scripted operator on the magvla_sim robot
    --teleop.type=magvla_touch --teleop.rig_config=rig.yaml  two Touch devices, magvla's mapping and clutch

Action: ``x_left.vel, y_left.vel, x_right.vel, y_right.vel``, ticks per step (deltas, like magvla datasets'
``action``); zero for an arm whose clutch is released. With ``--teleop.action=position`` (for a robot with
``--robot.action=position``): ``x_left.pos, ...``, where the arms are plus that move, target ticks.
``magvla_touch`` renders the workspace walls as force where the rig config turns force feedback on, and
``send_feedback`` takes ``force_{left,right}_{x,y,z}`` in newtons.
"""

from lerobot_teleoperator_magvla.config_magvla import MagvlaScriptedConfig, MagvlaTouchConfig
from lerobot_teleoperator_magvla.teleoperators import MagvlaScripted, MagvlaTouch

__all__ = ["MagvlaScripted", "MagvlaScriptedConfig", "MagvlaTouch", "MagvlaTouchConfig"]
