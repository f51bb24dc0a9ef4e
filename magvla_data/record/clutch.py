"""Corrections on the lab rig: a Touch clutch takes its arm from the policy, and the takeover is recorded.

    CameraThread (30 Hz) ──► newest frame (the policy's) ──┐
    control loop (control_hz x substeps):                  ├─► StreamLogger ─► LeadInBuffer ──► takeover
      clutch pressed on arm i? ──► ArmMapping (re-anchored at the press) ──► move_relative   ──► InterventionEpisode
      the policy's targets for the other arm (``commanded``) ─────────────┘                 (RAW2, backend hardware)

Pressing a clutch hands that arm to the operator at once: its mapping starts from where the arm is, so the arm
does not jump, and the policy's commands for it stop from that tick. Releasing hands it back. The first press
opens an intervention episode holding the last ``lead_in_s`` of the policy's control; the episode ends when no
clutch has been down for ``release_s``, and is recorded like ``magvla record --backend hardware`` records (every
servo sample, every uMp report, every frame, the commands of both arms), with the ``takeover`` metadata and a
curation trim at the press (``magvla_data/record/intervention.py``). Every operator command passes the
mapping's workspace and speed limits, every policy command ``SafetyLimits``. The policy is not known here: the
control loop (``magvla_model/control.py``) passes in its name and its commands. An arm whose mapping has no clutch
button (``clutch_button`` 0) has no press, so it is never handed over (``ArmMappingConfig.clutch_pressed``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any

import numpy as np

from magvla_data.contract import ARMS, RECORD_QUALITY
from magvla_data.errors import BadInput
from magvla_data.record.episode import EpisodeOrigin
from magvla_data.record.intervention import InterventionEpisode, Takeover
from magvla_data.record.session import Session
from magvla_data.record.streams import LeadInBuffer, StreamLogger, SwitchSink
from magvla_data.rig.camera_thread import CameraThread
from magvla_data.rig.interfaces import Camera, CameraFrame, DeviceLostError, Manipulator
from magvla_data.rig.teleop import ArmCommand, ArmMapping, ArmMappingConfig, send


class ClutchHandover:
    """The operator's side of a hardware rollout with corrections (module docstring).

    Args:
        session: The corrections session (backend hardware), opened with an owner.
        manipulators: Both uMp drivers (left, right).
        haptics: Both Touch devices (``read`` the newest sample, ``drain`` every sample since the last drain).
        mappings: Both arms' haptic mappings and limits (the rig config's).
        camera: The microscope; read on a ``CameraThread`` from ``start`` to ``close``.
        origin: The episodes' origin (``EpisodeOrigin.hardware``: task, operator, rig config, clocks).
        policy_name: The policy in control (recorded with each takeover).
        substeps: Teleop ticks per policy step (10: the hands at 100 Hz beside a 10 Hz policy).
        lead_in_s: Policy control kept before a takeover, s.
        release_s: An episode ends when no clutch has been down this long, s.
        jpeg_quality: Quality of the stored frames.
        clock_ns: The master clock (``time.monotonic_ns``).
    """

    def __init__(
        self,
        session: Session,
        manipulators: Sequence[Manipulator],
        haptics: Sequence[Any],
        mappings: Sequence[ArmMappingConfig],
        camera: Camera,
        origin: EpisodeOrigin,
        policy_name: str,
        substeps: int = 10,
        lead_in_s: float = 1.0,
        release_s: float = 1.0,
        jpeg_quality: int = RECORD_QUALITY,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if substeps < 1:
            raise BadInput(f"substeps must be >= 1, got {substeps!r}")
        self.session, self.manipulators, self.haptics = session, manipulators, haptics
        self.mapping_configs = mappings
        self.origin, self.policy_name = origin, policy_name
        self.substeps, self.release_s, self.jpeg_quality = substeps, release_s, jpeg_quality
        self.clock_ns = clock_ns
        self.buffer = LeadInBuffer(lead_in_s)
        self.sink = SwitchSink(self.buffer)
        self.streams = StreamLogger(manipulators, haptics)
        self.camera = CameraThread(camera, on_frame=lambda frame: self.streams.frame(self.sink, frame))
        self.mappings: list[ArmMapping | None] = [None, None]  # an arm's mapping while its clutch is down
        self.episode: InterventionEpisode | None = None
        self.episodes: list[int] = []  # indices of the episodes recorded
        self._last_held_ns = 0
        self._lock = threading.Lock()

    # -- lifecycle ---------------------------------------------------------------------------------------------
    def start(self) -> ClutchHandover:
        self.camera.start()
        return self

    def __enter__(self) -> ClutchHandover:
        return self.start()

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        """An open intervention episode ends with the run: complete, or aborted naming what stopped it."""
        if exc is None:
            self.close()
        elif isinstance(exc, DeviceLostError):
            self.close("aborted", str(exc))
        elif isinstance(exc, KeyboardInterrupt):
            self.close("aborted", "interrupted (Ctrl-C)")
        else:
            self.close("aborted", f"rollout stopped unexpectedly ({type(exc).__name__})")

    def latest_frame(self, timeout_s: float = 2.0) -> CameraFrame:
        """The camera's newest frame (waits for the first); DeviceLostError when the camera is gone."""
        return self.camera.latest(timeout_s)

    # -- one teleop tick -----------------------------------------------------------------------------------
    def tick(self, dt_s: float) -> tuple[bool, bool]:
        """Read both clutches, move the arms the operator holds, record; whether each arm is the operator's."""
        self.camera.check()
        now = self.clock_ns()
        commands: list[ArmCommand | None] = [None, None]
        for arm, name in enumerate(ARMS):
            sample = self.haptics[arm].read()
            config = self.mapping_configs[arm]
            pressed = config.clutch_pressed(sample.buttons)
            manip = self.manipulators[arm]
            if pressed and self.mappings[arm] is None:  # the press: the arm is the operator's from this tick
                manip.stop()
                self.mappings[arm] = ArmMapping.start(config, manip.read().position_ticks)
                self._takeover(now, arm)
            elif not pressed and self.mappings[arm] is not None:  # released: back to the policy
                self.mappings[arm] = None
                manip.stop()
                if self.episode is not None:
                    self.sink.event(now, "handback", arm=name)
            mapping = self.mappings[arm]
            if mapping is not None:
                commands[arm] = cmd = mapping.update(sample.position_mm, sample.buttons, dt_s)
                send(manip, config, cmd)
        self.streams.haptics(self.sink, now)
        self.streams.commands(self.sink, commands, now)
        self.streams.reports(self.sink, now)
        held = (self.mappings[0] is not None, self.mappings[1] is not None)
        if any(held):
            self._last_held_ns = now
        elif self.episode is not None and now - self._last_held_ns >= self.release_s * 1e9:
            self.end("complete", None)
        return held

    def commanded(self, state_ticks: np.ndarray, targets_ticks: np.ndarray, arms: Sequence[int]) -> None:
        """The policy's commands (targets (n, 2) for ``arms``) into the streams."""
        self.streams.policy_commands(self.sink, state_ticks, targets_ticks, self.clock_ns(), arms)

    # -- episodes ------------------------------------------------------------------------------------------
    def _takeover(self, now: int, arm: int) -> None:
        name = ARMS[arm]
        if self.episode is not None:
            self.sink.event(now, "takeover", trigger="clutch", detail=f"{name} clutch pressed", arms=[name])
            return
        takeover = Takeover(now, "clutch", f"{name} clutch pressed", (name,), self.policy_name)
        with self.sink.lock:  # the lead-in is replayed and the streams follow it, with nothing in between
            self.episode = InterventionEpisode(
                self.session,
                self.buffer,
                takeover,
                self.origin,
                self.jpeg_quality,
                with_ground_truth=False,
                threaded=True,
            )
            self.sink.target = self.episode.sink

    def end(self, status: str, reason: str | None) -> None:
        """Finish the open episode (if any); the streams go back to the lead-in buffer."""
        with self._lock:
            episode, self.episode = self.episode, None
        if episode is not None:
            self.sink.switch(self.buffer)
            entry = episode.finish(status, reason, self.clock_ns())
            self.episodes.append(entry.index)

    def close(self, status: str = "complete", reason: str | None = None) -> None:
        """Stop the camera thread and finish an open episode (idempotent)."""
        self.camera.close()
        self.end(status, reason)
