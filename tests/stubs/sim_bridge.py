"""The simulator behind the C-level stand-ins, so that the lab rig's whole code path runs closed loop in CI: the REAL
``sensapex`` and ``pyOpenHaptics`` packages over ``libum.c`` / ``libHD.c``, and a REAL ``cv2.VideoCapture`` (FFmpeg)
reading the simulator's microscope from a named pipe. Nothing leaves the machine.

    SimBridge thread (wall clock, ~500 Hz), under the simulator's lock:
      stand-in uMp targets, speeds, stops (follow mode) ──► SimManipulator (the uMp's speed and acceleration)
      LiveSimulator.advance_to(now): physics, the scripted operator (through the rig's own mappings: the inverse)
      SimManipulator positions ──► stand-in uMp positions (um)     hands, buttons ──► stand-in Touch (mm, bitmask)
      the forces the driver sent ◄── stand-in Touch (kept: ``forces``)
    camera thread: the scene rendered at 30 Hz ──► JPEG ──► FIFO ──► cv2.VideoCapture(fifo, CAP_FFMPEG)
    every physics step: (master clock ns, phase) kept in ``phases`` (the truth the labels are compared with)
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from magvla_data.contract import CAMERA_FPS
from magvla_data.rig.config import RigConfig
from magvla_data.rig.simulated import LiveSimulator

FFMPEG_OPTIONS = "probesize;32|analyzeduration;0|fflags;nobuffer|f;mjpeg"  # a live stream: no probing delay
EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"


def bridged_rig_yaml(folder: Path, **fields: Any) -> tuple[Path, Path]:
    """docs/examples/rig.yaml written to ``folder`` with the camera a pipe read by FFmpeg and ``fields`` added (e.g.
    ``simulator``): (the rig.yaml, the pipe the bridge writes the microscope to)."""
    import yaml

    data = yaml.safe_load(EXAMPLE.read_text())
    fifo = Path(folder) / "microscope.mjpeg"
    data["camera"] |= {"source": str(fifo), "backend": "ffmpeg"}
    path = Path(folder) / "rig.yaml"
    path.write_text(yaml.safe_dump(data | fields))
    return path, fifo


class SimBridge:
    """Drives the stand-ins from the simulator (module docstring).

    Args:
        config: The rig config the test opens (real devices; its ``simulator`` section says task and seed).
        ump: The stand-in uMp devices by id (``UmpStand.devices``).
        touch: The stand-in Touch devices (``TouchStand``).
        fifo: Where the microscope stream goes (created as a FIFO).
        role: The scripted operator's (``record`` or ``takeover``).
    """

    def __init__(self, config: RigConfig, ump: dict[int, Any], touch: Any, fifo: Path, role: str = "record") -> None:
        self.config, self.touch, self.fifo = config, touch, Path(fifo)
        self.devices = [ump[m.device_id] for m in config.manipulators]
        self.names = [h.name for h in config.haptics]
        self.sim = LiveSimulator(config, operator=True, role=role)
        self.upt = config.um_per_tick
        self.phases: list[tuple[int, int]] = []
        self.rendered_ns: list[int] = []  # the master-clock time of the scene each frame written to the pipe shows
        self.positions: list[tuple[int, np.ndarray]] = []  # (master clock ns, (2, 2) arm x, y ticks)
        self.forces: list[np.ndarray] = []
        self._scene = -1
        self._seen: list[tuple[Any, ...]] = [(), ()]
        self._stop = threading.Event()
        self._go = threading.Event()
        with self.sim.lock:
            self._sync_out()
        if self.fifo.exists():
            self.fifo.unlink()
        os.mkfifo(self.fifo)
        self._threads = [
            threading.Thread(target=self._run, name="sim-bridge", daemon=True),
            threading.Thread(target=self._camera, name="sim-bridge-camera", daemon=True),
        ]

    def start(self, running: bool = True) -> SimBridge:
        """Start the threads; the simulator's time runs from ``go`` (``running``: at once). A magvla process that is
        still opening the rig would otherwise miss the scripted operator's first press of the episode button."""
        if running:
            self._go.set()
        for thread in self._threads:
            thread.start()
        return self

    def go(self) -> None:
        with self.sim.lock:
            self.sim.restart_clock()
        self._go.set()

    def use_mappings(self, mappings: Any) -> None:
        with self.sim.lock:
            self.sim.use_mappings(mappings)

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(OSError):  # a camera thread still waiting for its reader: open the pipe's other end
            os.close(os.open(self.fifo, os.O_RDONLY | os.O_NONBLOCK))
        for thread in self._threads:
            thread.join(timeout=3.0)
        with contextlib.suppress(OSError):
            self.fifo.unlink()

    # -- the devices -----------------------------------------------------------------------------------------
    def _sync_in(self) -> None:
        """The moves the real driver sent to the stand-in uMp go to the simulator's arms."""
        for arm, device in enumerate(self.devices):
            target_um, speed, stops = device.motion()
            seen = (tuple(np.round(target_um[:3], 3)), round(speed, 3), stops)
            if seen == self._seen[arm]:
                continue
            manipulator = self.sim.rig.manipulators[arm]
            if self._seen[arm] and stops != self._seen[arm][2]:  # a stop (the wrapper stops before a new goto)
                manipulator.stop()
            target = target_um[:3] / self.upt
            if np.isfinite(target).all() and np.abs(target - manipulator.position_ticks).max() * self.upt > 0.5:
                manipulator.move_absolute(target, max(speed, 1.0))
            self._seen[arm] = seen

    def _sync_out(self) -> None:
        """Where the simulator's arms are to the stand-in uMp; the scripted hands to the stand-in Touch."""
        rig = self.sim.rig
        new_scene = self.sim.scene != self._scene
        for arm, device in enumerate(self.devices):
            device.set_position(rig.manipulators[arm].position_ticks * self.upt)
            if new_scene:  # a new layout: the arms are where it put them, with no move pending
                device.follow(True)
                self._seen[arm] = ()
        self._scene = self.sim.scene
        for arm, name in enumerate(self.names):
            hand = rig.haptics[arm]
            self.touch.set(name, list(hand.position_mm), hand.buttons)
        now = self.sim.clock_ns()
        self.phases.append((now, rig.ground_truth.phase))
        self.positions.append((now, np.stack([m.position_ticks[:2].copy() for m in rig.manipulators])))

    def _run(self) -> None:
        while not self._stop.is_set():
            with self.sim.lock:
                self._sync_in()
                if self._go.is_set():
                    self.sim.advance_to(self.sim.clock_ns())
                self._sync_out()
            time.sleep(0.002)

    # -- the microscope --------------------------------------------------------------------------------------
    def _camera(self) -> None:
        period = 1.0 / CAMERA_FPS
        try:
            with open(self.fifo, "wb", buffering=0) as stream:  # blocks until the camera driver opens it
                next_t = time.monotonic()
                while not self._stop.is_set():
                    with self.sim.lock:
                        rig = self.sim.rig
                        world = rig.world
                        pose = (
                            np.array(world.robot.position),
                            float(world.robot.angle),
                            np.array(world.cargo.position),
                        )
                        shown_ns = self.sim.clock_ns()
                    image = rig.renderer.render(
                        *pose
                    )  # RGB; a scene's first frame draws its static layers outside the lock
                    ok, jpeg = cv2.imencode(
                        ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90]
                    )
                    stream.write(jpeg.tobytes())
                    self.rendered_ns.append(shown_ns)
                    next_t += period
                    time.sleep(max(0.0, next_t - time.monotonic()))
        except (BrokenPipeError, OSError):
            return  # the camera driver closed the stream

    def shown_at(self, seqs: np.ndarray) -> np.ndarray:
        """The master-clock time of the scene in each frame the camera driver received (its ``seq``: frames come
        through the pipe in order, none lost), whatever the pipe's latency on a loaded machine."""
        return np.asarray(self.rendered_ns, dtype=np.int64)[np.asarray(seqs, dtype=np.int64) - 1]

    def phase_at(self, host_ns: np.ndarray) -> np.ndarray:
        """The simulator's phase at each master-clock time."""
        t = np.array([p[0] for p in self.phases])
        phase = np.array([p[1] for p in self.phases])
        return phase[np.clip(np.searchsorted(t, host_ns, side="right") - 1, 0, len(t) - 1)]
