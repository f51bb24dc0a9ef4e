"""What the LeRobot plugins share: the opened manipulators of a rig (and its simulator, where it has one), by name,
for a teleoperator in the same process (the ``magvla_touch`` teleoperator starts its mapping where the robot's arms
are; ``magvla_scripted`` moves the simulator's hands), and the calibration hooks of devices that LeRobot has nothing
to calibrate on (``Precalibrated``)."""

from __future__ import annotations

from typing import Any

_RIGS: dict[str, tuple[tuple[Any, ...], Any]] = {}


def register(name: str, manipulators: tuple[Any, ...], simulator: Any = None) -> None:
    _RIGS[name] = (manipulators, simulator)


def unregister(name: str) -> None:
    _RIGS.pop(name, None)


def lookup(name: str) -> tuple[Any, ...] | None:
    """The manipulators of the rig named ``name`` in this process."""
    return _RIGS[name][0] if name in _RIGS else None


def simulator(name: str) -> Any:
    """The simulator (``rig.simulated.LiveSimulator``) of the rig named ``name`` in this process, or None."""
    return _RIGS[name][1] if name in _RIGS else None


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
