"""Configs of magvla's LeRobot teleoperators: ``--teleop.type=magvla_scripted`` and ``--teleop.type=magvla_touch``."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators.config import TeleoperatorConfig

from magvla_data.plugin_config import PluginConfigError, check_action, check_rig_config


@TeleoperatorConfig.register_subclass("magvla_scripted")
@dataclass(kw_only=True)
class MagvlaScriptedConfig(TeleoperatorConfig):
    """magvla's scripted bimanual operator, driving the ``magvla_sim`` robot of the same process.

    Args:
        style: Operator style (steady, cautious, hasty, reclutcher); drawn from the layout's seed if None.
        sim_name: The ``magvla_sim`` robot's ``sim_name``.
        action: ``delta`` (the hands' move, ticks per step) or ``position`` (where the arms are plus that move:
            target ticks), as the robot's ``--robot.action``.
    """

    style: str | None = None
    sim_name: str = "magvla_sim"
    action: str = "delta"

    def __post_init__(self) -> None:
        from magvla_data.sim.operator import STYLES

        check_action("teleop", self.action)
        if self.style is not None and self.style not in STYLES:
            raise PluginConfigError("teleop", "style", f"must be one of {', '.join(STYLES)}, got {self.style!r}")


@TeleoperatorConfig.register_subclass("magvla_touch")
@dataclass(kw_only=True)
class MagvlaTouchConfig(TeleoperatorConfig):
    """The two Geomagic Touch devices through magvla's mapping, clutch and limits (from a magvla rig config).

    Args:
        rig_config: Path of the rig config (YAML or TOML, docs/hardware.md).
        rig_name: The ``magvla_rig`` robot's ``rig_name`` (the mapping starts where its arms are).
        action: ``delta`` or ``position`` (where the ``magvla_rig`` robot's arms are plus the hands' move; the
            mapping's own commanded position without such a robot), as the robot's ``--robot.action``.
    """

    rig_config: str = "rig.yaml"
    rig_name: str = "magvla_rig"
    action: str = "delta"

    def __post_init__(self) -> None:
        check_rig_config("teleop", self.rig_config)
        check_action("teleop", self.action)
