"""The rig config file (YAML or TOML): devices, mapping and limits of a real rig.

Example (``docs/hardware.md`` explains every field)::

    um_per_tick: 1.0
    control_hz: 120
    sensapex: {address: 169.254.255.255, group: 0}
    manipulators:
      left:  {device_id: 1, max_speed_um_s: 1500, max_acceleration_um_s2: 10000,
              workspace_min_ticks: [500, 500, 0], workspace_max_ticks: [19500, 19500, 20000]}
      right: {device_id: 2, ...}
    haptics:
      left:  {name: Left Touch}
      right: {name: Right Touch}
    camera: {source: 0, width: 1280, height: 960, fps: 30, fourcc: MJPG}
    mapping:
      left:  {scale_ticks_per_mm: 200, axis_matrix: [[1, 0, 0], [0, 0, 1]], clutch_button: 1, deadband_mm: 0.05,
              workspace_min_ticks: [500, 500], workspace_max_ticks: [19500, 19500], max_speed_ticks_s: 1500}
      right: {...}
    episode_button: 2        # a Touch button that starts / ends an episode (0 = keyboard only)

Any device may be ``simulated`` (``left: simulated``, ``camera: simulated``): the manipulators and the microscope
from the simulator running on the wall clock, the Touch devices replaced by the scripted operator; the
``simulator`` section says which task and layout (``rig/simulated.py``, docs/hardware.md "Rehearsing")::

    simulator: {task: A, seed: 0}
    manipulators: {left: simulated, right: simulated}
    haptics: {left: simulated, right: simulated}
    camera: simulated

Every problem is reported as one line naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from magvla_data.contract import check_task
from magvla_data.errors import BadInput, ConfigError
from magvla_data.force import ForceFeedbackConfig
from magvla_data.rig.limits import ArmLimits
from magvla_data.rig.teleop import ArmMappingConfig

CAMERA_BACKENDS = ("v4l2", "ffmpeg", "any")


class RigConfigError(BadInput):
    """A bad rig config file; the message names the file and the field."""


@dataclass(frozen=True)
class ManipulatorConfig:
    """One Sensapex uMp.

    Args:
        device_id: The uMp's device id (as listed by the Sensapex SDK); not used when simulated.
        max_speed_um_s: Speed limit applied to every command, um/s.
        max_acceleration_um_s2: Acceleration limit passed to the device, um/s^2.
        workspace_min_ticks: Lowest (x, y, z) position any command may reach, ticks.
        workspace_max_ticks: Highest (x, y, z) position any command may reach, ticks.
        simulated: The simulator's manipulator instead of a uMp (``rig/simulated.py``).
    """

    device_id: int = -1
    max_speed_um_s: float = 1500.0
    max_acceleration_um_s2: float = 10000.0
    workspace_min_ticks: tuple[float, float, float] = (0.0, 0.0, 0.0)
    workspace_max_ticks: tuple[float, float, float] = (20000.0, 20000.0, 20000.0)
    simulated: bool = False

    def __post_init__(self) -> None:
        if self.device_id < 0 and not self.simulated:
            raise ConfigError("device_id must be >= 0 (or the manipulator simulated)")
        if not self.max_speed_um_s > 0 or not self.max_acceleration_um_s2 > 0:
            raise ConfigError("max_speed_um_s and max_acceleration_um_s2 must be > 0")
        if len(self.workspace_min_ticks) != 3 or len(self.workspace_max_ticks) != 3:
            raise ConfigError("workspace_min_ticks and workspace_max_ticks need 3 values (x, y, z)")
        self.limits(1.0)  # the box as ArmLimits checks it

    def limits(self, um_per_tick: float) -> ArmLimits:
        """The device's own travel and speed, (x, y, z) ticks and ticks/s: what the driver clamps every command to
        (below the arm's mapping limits, which the commands pass first)."""
        return ArmLimits(self.workspace_min_ticks, self.workspace_max_ticks, self.max_speed_um_s / um_per_tick)


@dataclass(frozen=True)
class HapticConfig:
    """One Geomagic Touch.

    Args:
        name: The device name configured in the Touch Setup utility (e.g. "Left Touch").
        force_feedback: Walls at the arm's workspace limits and the clutch detent (``magvla_data/force.py``).
        simulated: The scripted operator's hand instead of a Touch (``rig/simulated.py``).
    """

    name: str = ""
    force_feedback: ForceFeedbackConfig = dataclasses.field(default_factory=ForceFeedbackConfig)
    simulated: bool = False

    def __post_init__(self) -> None:
        if not self.name and not self.simulated:
            raise ConfigError("name must not be empty")


@dataclass(frozen=True)
class CameraConfig:
    """The microscope camera (OpenCV / V4L2).

    Args:
        source: Camera index (0) or device path (/dev/video2).
        width: Frame width in pixels.
        height: Frame height in pixels.
        fps: Frame rate.
        fourcc: Pixel format requested from the driver (MJPG lets USB cameras reach 1280x960 at 30 Hz).
        backend: OpenCV capture backend: "v4l2" (Linux cameras), "ffmpeg" (a video file or stream, e.g. to
            replay a recorded microscope video through the same driver) or "any" (OpenCV chooses).
        um_per_px: Image scale at the sample, micrometres per pixel (calibrate with a stage micrometer; recorded
            with every episode, used by the phase labeller to size the cargo and its motion).
        simulated: The simulator's microscope instead of a camera (``rig/simulated.py``).
    """

    source: int | str = 0
    width: int = 1280
    height: int = 960
    fps: float = 30.0
    fourcc: str = "MJPG"
    backend: str = "v4l2"
    um_per_px: float = 5.0
    simulated: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.um_per_px, int | float) and math.isfinite(self.um_per_px) and self.um_per_px > 0):
            raise ConfigError(f"um_per_px must be a finite number > 0, got {self.um_per_px!r}")
        if self.backend not in CAMERA_BACKENDS:
            raise ConfigError(f"backend must be one of {', '.join(CAMERA_BACKENDS)}, got {self.backend!r}")
        if self.width < 16 or self.height < 16 or not self.fps > 0:
            raise ConfigError("width, height must be >= 16 and fps > 0")
        if len(self.fourcc) != 4:
            raise ConfigError(f"fourcc must have 4 characters, got {self.fourcc!r}")


@dataclass(frozen=True)
class SimulatorConfig:
    """The simulator behind a rig's simulated devices.

    Args:
        task: "A", "B" or "C": the phantom it simulates.
        seed: Layout of the first scene; each scene after a finished episode takes the next.
        style: The scripted operator's style (None: drawn from each scene's seed).
        settle_s: The scripted operator presses the episode button this long after a scene is laid out, s.
        hold_s: ... and again this long after the cargo entered the goal, s (the episode's end).
        takeover_stall_s: In a rollout with corrections the scripted operator watches the policy and takes both
            arms over (the clutches) when the task made no progress for this long, s (``TakeoverTrigger``).
        force_cue_n_per_un: A haptic cue on the Touch devices while recording, N per uN of magnetic force on the
            robot (0: off; capped at 0.5 N), along the hand direction that moves the arm with that force.
    """

    task: str = "A"
    seed: int = 0
    style: str | None = None
    settle_s: float = 0.5
    hold_s: float = 0.5
    takeover_stall_s: float = 4.0
    force_cue_n_per_un: float = 0.0

    def __post_init__(self) -> None:
        check_task(self.task, "task")
        if not (math.isfinite(self.force_cue_n_per_un) and self.force_cue_n_per_un >= 0):
            raise ConfigError(
                f"force_cue_n_per_un (--force-cue) must be a finite number >= 0, got {self.force_cue_n_per_un!r}"
            )
        if self.seed < 0:
            raise ConfigError(f"seed must be >= 0, got {self.seed!r}")
        if not (math.isfinite(self.settle_s) and math.isfinite(self.hold_s)) or self.settle_s < 0 or self.hold_s < 0:
            raise ConfigError("settle_s and hold_s must be finite numbers >= 0")
        if not (math.isfinite(self.takeover_stall_s) and self.takeover_stall_s > 0):
            raise ConfigError(f"takeover_stall_s must be a finite number > 0, got {self.takeover_stall_s!r}")


@dataclass(frozen=True)
class RigConfig:
    """A real rig.

    Args:
        manipulators: (left, right) manipulators.
        haptics: (left, right) haptic devices.
        mapping: (left, right) haptic -> manipulator mappings and their limits.
        camera: The microscope camera.
        um_per_tick: Micrometres per position tick (recorded in every episode).
        control_hz: Rate of the teleoperation control loop (>= 100).
        sensapex_address: Broadcast address of the Sensapex network.
        sensapex_group: Sensapex device group.
        episode_button: Touch button bitmask that starts and ends an episode (0 = keyboard only).
        haptic_timeout_s: A Touch whose last servo sample is older than this counts as lost, s.
        simulator: What the simulated devices simulate (used only where a device is ``simulated``).
    """

    manipulators: tuple[ManipulatorConfig, ManipulatorConfig]
    haptics: tuple[HapticConfig, HapticConfig]
    mapping: tuple[ArmMappingConfig, ArmMappingConfig]
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    um_per_tick: float = 1.0
    control_hz: float = 120.0
    sensapex_address: str = "169.254.255.255"
    sensapex_group: int = 0
    episode_button: int = 2
    haptic_timeout_s: float = 0.25
    simulator: SimulatorConfig = dataclasses.field(default_factory=SimulatorConfig)

    def __post_init__(self) -> None:
        if not 0.01 <= self.haptic_timeout_s <= 2.0:
            raise ConfigError("haptic_timeout_s must be within 0.01-2 s")
        if not self.um_per_tick > 0:
            raise ConfigError("um_per_tick must be > 0")
        if self.control_hz < 100:
            raise ConfigError("control_hz must be >= 100")
        if self.episode_button < 0:
            raise ConfigError("episode_button must be >= 0")
        for m in self.mapping:
            if self.episode_button and m.clutch_button & self.episode_button:
                raise ConfigError("episode_button must differ from the clutch buttons")
        real = [m.device_id for m in self.manipulators if not m.simulated]
        if len(set(real)) < len(real):
            raise ConfigError("the left and right manipulators need different device ids")
        if self.manipulators[0].simulated != self.manipulators[1].simulated:
            raise ConfigError("simulate both manipulators or neither (the simulator moves both magnets)")
        if self.haptics[0].simulated != self.haptics[1].simulated:
            raise ConfigError("simulate both haptic devices or neither (the scripted operator uses both hands)")
        if (self.haptics[0].simulated or self.camera.simulated) and not self.manipulators[0].simulated:
            raise ConfigError(
                "a simulated Touch or camera needs simulated manipulators (they act on and see the simulator)"
            )

    @property
    def simulated(self) -> bool:
        """Whether any device is the simulator's."""
        return self.manipulators[0].simulated or self.haptics[0].simulated or self.camera.simulated


def _conforms(value: Any, hint: Any) -> bool:
    """Whether a value read from YAML/TOML fits a field's annotation (numbers finite, no bools for numbers)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is float:
        return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint in (str, bool):
        return isinstance(value, hint)
    if hint is type(None):
        return value is None
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return isinstance(value, hint)
    if origin in (typing.Union, types.UnionType):
        return any(_conforms(value, a) for a in args)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_conforms(v, args[0]) for v in value)
        return len(value) == len(args) and all(_conforms(v, a) for v, a in zip(value, args, strict=True))
    return True


def _type_name(hint: Any) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return f"a list of {_type_name(args[0]).removeprefix('a ').removeprefix('an ')}s"
    if origin is tuple:
        return f"a list of {len(args)} ({', '.join(_type_name(a) for a in args)})"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in args)
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}.get(hint, str(hint))


def check_field(cls: type, name: str, value: Any, where: str, label: str | None = None) -> Any:
    """``value`` for field ``name`` of ``cls``, or RigConfigError naming ``where``, the field and the type."""
    hint = typing.get_type_hints(cls)[name]
    if not _conforms(value, hint):
        raise RigConfigError(f"{where}: {label or name}: expected {_type_name(hint)}, got {value!r}")
    if isinstance(value, list):
        return tuple(tuple(r) if isinstance(r, list) else r for r in value)
    return value


def _build(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise RigConfigError(f"{where}: expected a mapping")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise RigConfigError(f"{where}: unknown field {unknown[0]!r} (known: {', '.join(sorted(names))})")
    hints = typing.get_type_hints(cls)
    kwargs = {
        k: _build(hints[k], v, f"{where}.{k}") if dataclasses.is_dataclass(hints[k]) else check_field(cls, k, v, where)
        for k, v in data.items()
    }
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise RigConfigError(f"{where}: {exc}") from None
    except ValueError as exc:
        raise RigConfigError(f"{where}: {exc}") from None


SIMULATED = "simulated"  # a device entry that is the simulator's (``left: simulated``, ``camera: simulated``)


def _device(cls: type, data: Any, where: str) -> Any:
    """A device section, or the word ``simulated`` for the simulator's device."""
    if data == SIMULATED:
        data = {"simulated": True}
    return _build(cls, data, where)


def _pair(data: dict[str, Any], key: str, cls: type, path: Path) -> tuple[Any, Any]:
    section = data.get(key)
    if not isinstance(section, dict) or set(section) != {"left", "right"}:
        raise RigConfigError(f"{path}: {key}: needs exactly 'left' and 'right'")
    build = _device if cls is not ArmMappingConfig else _build
    return (build(cls, section["left"], f"{path}: {key}.left"), build(cls, section["right"], f"{path}: {key}.right"))


def load_rig_config(path: Path) -> RigConfig:
    """Read and validate a rig config (.yaml / .yml / .toml)."""
    path = Path(path)
    if not path.is_file():
        raise RigConfigError(f"{path}: no such rig config file")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise RigConfigError(f"{path}: not a text file") from None
    try:
        if path.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        elif path.suffix.lower() in (".yaml", ".yml"):
            data = yaml.safe_load(text)
        else:
            raise RigConfigError(f"{path}: rig configs are .yaml, .yml or .toml files")
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as exc:
        first = str(exc).splitlines()[0]
        raise RigConfigError(f"{path}: not valid {path.suffix[1:].upper()}: {first}") from None
    if not isinstance(data, dict):
        raise RigConfigError(f"{path}: expected a mapping at the top level")
    top = dict(data)
    sensapex = top.pop("sensapex", {}) or {}
    kwargs: dict[str, Any] = {
        "manipulators": _pair(top, "manipulators", ManipulatorConfig, path),
        "haptics": _pair(top, "haptics", HapticConfig, path),
        "mapping": _pair(top, "mapping", ArmMappingConfig, path)
        if "mapping" in top
        else (ArmMappingConfig(), ArmMappingConfig()),
    }
    for key in ("manipulators", "haptics", "mapping"):
        top.pop(key, None)
    if "camera" in top:
        kwargs["camera"] = _device(CameraConfig, top.pop("camera"), f"{path}: camera")
    if "simulator" in top:
        kwargs["simulator"] = _build(SimulatorConfig, top.pop("simulator"), f"{path}: simulator")
    if not isinstance(sensapex, dict):
        raise RigConfigError(f"{path}: sensapex: expected a mapping {{address, group}}")
    unknown = sorted(set(sensapex) - {"address", "group"})
    if unknown:
        raise RigConfigError(f"{path}: sensapex: unknown field {unknown[0]!r} (known: address, group)")
    if "address" in sensapex:
        kwargs["sensapex_address"] = check_field(
            RigConfig, "sensapex_address", sensapex["address"], str(path), "sensapex.address"
        )
    if "group" in sensapex:
        kwargs["sensapex_group"] = check_field(
            RigConfig, "sensapex_group", sensapex["group"], str(path), "sensapex.group"
        )
    for key in ("um_per_tick", "control_hz", "episode_button", "haptic_timeout_s"):
        if key in top:
            kwargs[key] = check_field(RigConfig, key, top.pop(key), str(path))
    if top:
        raise RigConfigError(f"{path}: unknown field {sorted(top)[0]!r}")
    try:
        return RigConfig(**kwargs)
    except ValueError as exc:
        raise RigConfigError(f"{path}: {exc}") from None


def rig_config_dict(config: RigConfig) -> dict[str, Any]:
    """JSON-ready copy (recorded in every raw episode)."""
    return dataclasses.asdict(config)
