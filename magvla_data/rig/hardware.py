"""The lab rig opened as one object (``HardwareRig``) by ``magvla record``, ``magvla rollout`` and the corrections.

with open_rig(config_path, haptics=True) as rig:   # every device, or one line naming the file and the device
    ...                                             # rig.manipulators, rig.camera, rig.haptics, rig.teleop
# closed on every path: forces zeroed, both arms stopped, each device closed (even if another fails)
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from magvla_data.errors import BadInput
from magvla_data.force import TOUCH_CONTINUOUS_N, HapticForce
from magvla_data.pacing import SteppedClock, WallClock
from magvla_data.rig.config import RigConfig, load_rig_config
from magvla_data.rig.interfaces import Camera, DeviceLostError
from magvla_data.rig.opencv_camera import OpenCVCamera
from magvla_data.rig.sensapex_uMp import HardwareSDKMissing, open_manipulators
from magvla_data.rig.simulated import SimulatedTouchPair, simulated_parts
from magvla_data.rig.teleop import ArmMapping, TeleopLoop
from magvla_data.rig.touch import TouchPair


class HardwareRig:
    """The opened devices of a real rig: both uMp arms, the camera and (``haptics``) both Touch devices with
    their teleop mappings and force feedback. ``magvla record`` and ``magvla rollout`` open the rig with it; a
    rollout without corrections opens no Touch (``haptics=False``)."""

    def __init__(
        self,
        config: RigConfig,
        haptics: bool = True,
        operator_role: str = "record",
        clock: WallClock | SteppedClock | None = None,
    ) -> None:
        self.config = config
        self.clock = clock if clock is not None else WallClock()
        if self.clock.stepped and not _all_simulated(config, haptics):
            raise BadInput("a stepped clock needs a rig whose every device is simulated (rig.yaml: `simulated`)")
        self._closed = False
        self.touch: TouchPair | SimulatedTouchPair | None = None
        self.teleop: TeleopLoop | None = None
        opened: list[Any] = []
        # where rig.yaml says simulated (rig/simulated.py)
        parts = simulated_parts(config, haptics, operator_role, self.clock.now_ns)
        sim = self.simulator = parts.simulator if parts is not None else None
        try:
            if parts is not None and parts.manipulators is not None:
                self.manipulators: tuple[Any, Any] = parts.manipulators
            else:
                self.manipulators = open_manipulators(config)
            opened.extend(self.manipulators)
            if parts is not None and parts.touch is not None:
                self.touch = parts.touch
            elif haptics:
                feedback = any(h.force_feedback.active for h in config.haptics)
                self.touch = TouchPair(
                    (config.haptics[0].name, config.haptics[1].name),
                    stale_s=config.haptic_timeout_s,
                    max_force_n=TOUCH_CONTINUOUS_N if feedback else None,
                )
                opened.append(self.touch)
            simulated_camera = parts.camera if parts is not None else None
            self.camera: Camera = simulated_camera if simulated_camera is not None else OpenCVCamera(config.camera)
            opened.append(self.camera)
        except BaseException:
            for device in reversed(opened):
                with contextlib.suppress(Exception):
                    device.close()
            raise
        self.mappings = tuple(
            ArmMapping.start(config.mapping[i], self.manipulators[i].read().position_ticks) for i in range(2)
        )
        self.forces = tuple(HapticForce(config.haptics[i].force_feedback) for i in range(2))
        if self.touch is not None:
            self.teleop = TeleopLoop(self.touch.devices, self.manipulators, self.mappings)  # type: ignore[arg-type]
        if sim is not None:
            sim.use_mappings(self.mappings)  # the scripted operator plans its hands through the rig's mappings
            if isinstance(self.clock, SteppedClock):
                self.clock.follow(sim.catch_up)  # the simulator follows the loop's waits, no thread of its own
            else:
                sim.start()

    @property
    def stepped(self) -> bool:
        """Whether the rig's simulator is stepped by its loop's waits (the loop then reads the camera when a frame is
        due, with no camera thread)."""
        return self.clock.stepped

    @property
    def haptics(self) -> TouchPair | SimulatedTouchPair:
        """Both Touch devices (a rig opened with ``haptics=False`` has none)."""
        if self.touch is None:
            raise RuntimeError("this rig was opened without its Touch devices (haptics=False)")
        return self.touch

    def render_forces(self, tick: Any, recording: bool) -> list[tuple[np.ndarray, np.ndarray]]:
        """Send each Touch its force for this tick (zero unless an episode is recording); (force, wall) per arm."""
        out = []
        t_s = self.clock.now_ns() / 1e9
        sim = self.simulator
        cue = sim is not None and sim.config.simulator.force_cue_n_per_un > 0  # the magnetic force, not the walls
        for i in range(2):
            sample, command = tick.haptic[i], tick.commands[i]
            wall = self.mappings[i].wall_overshoot_mm(sample.position_mm) if command.engaged else np.zeros(3)
            if recording and cue and sim is not None:
                with sim.lock:
                    force = sim.force_cue(i, sample.position_mm, command.engaged)
            elif recording:
                force = self.forces[i].update(wall, sample.position_mm, command.engaged, t_s)
            else:
                self.forces[i].reset()
                force = np.zeros(3)
            out.append((self.haptics.devices[i].set_force(force), wall))
        return out

    def zero_forces(self) -> None:
        if self.touch is None:
            return
        for i in range(2):
            with contextlib.suppress(Exception):
                self.forces[i].reset()
                self.touch.devices[i].set_force(np.zeros(3))

    def stop_motion(self) -> None:
        """Zero the forces and stop both arms at once (an arm that is gone is passed over)."""
        self.zero_forces()
        for arm in self.manipulators:
            with contextlib.suppress(Exception):
                arm.stop()

    def __enter__(self) -> HardwareRig:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Zero the forces, stop both arms, close every device (each one even if another fails); idempotent."""
        if self._closed:
            return
        self._closed = True
        self.stop_motion()
        devices: list[Any] = [self.camera, *([self.touch] if self.touch is not None else []), *self.manipulators]
        for device in devices:
            with contextlib.suppress(Exception):
                device.close()
        if self.simulator is not None:
            self.simulator.close()


def _all_simulated(config: RigConfig, haptics: bool) -> bool:
    return config.manipulators[0].simulated and config.camera.simulated and (not haptics or config.haptics[0].simulated)


class RigOpenError(BadInput):
    """A device of the rig config did not open (missing, not answering, its SDK not installed); names the file."""


def open_rig(
    config_path: Path,
    haptics: bool = True,
    operator_role: str = "record",
    clock: WallClock | SteppedClock | None = None,
) -> HardwareRig:
    """The rig of ``config_path`` opened, or RigOpenError naming the file and the device (nothing left open).

    ``operator_role``: what a simulated operator at the Touch devices' place does (``rig/simulated.py``): ``record``
    (``magvla record``) or ``takeover`` (a rollout with corrections). ``clock``: the master clock (the wall's; a
    ``SteppedClock`` only for a config whose every device is simulated)."""
    config = load_rig_config(config_path)
    try:
        return HardwareRig(config, haptics=haptics, operator_role=operator_role, clock=clock)
    except HardwareSDKMissing as exc:
        raise RigOpenError(str(exc)) from None
    except (DeviceLostError, BadInput) as exc:
        raise RigOpenError(f"{config_path}: {exc}") from None
