"""Configs of magvla's LeRobot robots: ``--robot.type=magvla_sim`` and ``--robot.type=magvla_rig``."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.robots.config import RobotConfig

from magvla_data.plugin_config import PluginConfigError, check_action, check_positive, check_rig_config, check_task


@RobotConfig.register_subclass("magvla_sim")
@dataclass(kw_only=True)
class MagvlaSimConfig(RobotConfig):
    """The simulated rig on the wall clock.

    Args:
        task: A, B or C (``--robot.task=B``).
        seed: Seed of the first layout; a new layout (seed + 1, ...) starts after each success.
        hold_s: Seconds the cargo stays in the goal before the next layout.
        sim_name: Name under which the ``magvla_scripted`` teleoperator finds this rig (same process).
        action: What an action is: ``delta`` (``x_left.vel``, ...: ticks per step, as magvla datasets' action) or
            ``position`` (``x_left.pos``, ...: target ticks; sent again it holds the arms: LeRobot's dagger). Either
            kind is accepted; this one is declared, recorded and returned.
    """

    task: str = "A"
    seed: int = 0
    hold_s: float = 1.0
    sim_name: str = "magvla_sim"
    action: str = "delta"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_task("robot", self.task)
        check_action("robot", self.action)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise PluginConfigError("robot", "seed", f"must be an integer >= 0, got {self.seed!r}")
        check_positive("robot", "hold_s", self.hold_s)
        if not self.sim_name:
            raise PluginConfigError("robot", "sim_name", "must not be empty")


@RobotConfig.register_subclass("magvla_rig")
@dataclass(kw_only=True)
class MagvlaRigConfig(RobotConfig):
    """The lab rig: both uMp manipulators and the microscope camera from a magvla rig config.

    Args:
        rig_config: Path of the rig config (YAML or TOML, docs/hardware.md) (``--robot.rig_config=rig.yaml``).
        rig_name: Name under which the ``magvla_touch`` teleoperator finds this rig's arm positions.
        action: ``delta`` or ``position``, as ``magvla_sim``'s.
    """

    rig_config: str = "rig.yaml"
    rig_name: str = "magvla_rig"
    action: str = "delta"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_rig_config("robot", self.rig_config)
        check_action("robot", self.action)
