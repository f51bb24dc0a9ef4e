"""The opened manipulators of a rig, by name, for a teleoperator in the same process (LeRobot plugins: the
``magvla_touch`` teleoperator starts its mapping where the ``magvla_rig`` robot's arms are)."""

from __future__ import annotations

from typing import Any

_RIGS: dict[str, tuple[Any, ...]] = {}


def register(name: str, manipulators: tuple[Any, ...]) -> None:
    _RIGS[name] = manipulators


def unregister(name: str) -> None:
    _RIGS.pop(name, None)


def lookup(name: str) -> tuple[Any, ...] | None:
    return _RIGS.get(name)
