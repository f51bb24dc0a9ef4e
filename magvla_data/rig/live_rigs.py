"""What the LeRobot plugins share: the opened manipulators of a rig, by name, for a teleoperator in the same
process (the ``magvla_touch`` teleoperator starts its mapping where the ``magvla_rig`` robot's arms are), and the
calibration hooks of devices that LeRobot has nothing to calibrate on (``Precalibrated``)."""

from __future__ import annotations

from typing import Any

_RIGS: dict[str, tuple[Any, ...]] = {}


def register(name: str, manipulators: tuple[Any, ...]) -> None:
    _RIGS[name] = manipulators


def unregister(name: str) -> None:
    _RIGS.pop(name, None)


def lookup(name: str) -> tuple[Any, ...] | None:
    return _RIGS.get(name)


class Precalibrated:
    """LeRobot's ``is_calibrated`` / ``calibrate`` / ``configure`` for magvla's devices (mix in before ``Robot`` or
    ``Teleoperator``): the uMp report calibrated positions, the Touch is calibrated with its own Touch Diagnostic
    tool, the simulator needs nothing, and every limit comes from the rig config."""

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        """Nothing to calibrate through LeRobot."""

    def configure(self) -> None:
        """Nothing to write to the devices: the limits come from the rig config."""
