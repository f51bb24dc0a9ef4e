"""Corrections on the lab rig: a Touch clutch takes its arm from the policy, and the takeover is recorded.

    camera thread (30 Hz) ──► newest frame (the policy's) ──┐
    control loop (control_hz x substeps):                   ├─► LeadInBuffer ──► takeover ──► InterventionEpisode
      clutch down on arm i? ──► ArmMapping (re-anchored at the press) ──► move_relative    (RAW2, backend hardware)
      the policy's targets for the other arm ──────────────────────────────────────────────┘

Pressing a clutch hands that arm to the operator at once: its mapping starts from where the arm is, so the arm
does not jump, and the policy's commands for it stop from that tick. Releasing hands it back. The first press
opens an intervention episode holding the last ``lead_in_s`` of the policy's control; the episode ends when no
clutch has been down for ``release_s``, and is recorded like ``magvla record --backend hardware`` records (every
servo sample, every uMp report, every frame, the commands of both arms), with the ``takeover`` metadata and a
curation trim at the press (``magvla_data/record/intervention.py``). Every operator command passes the
mapping's workspace and speed limits, every policy command ``SafetyLimits``.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from magvla_data.contract import ARMS
from magvla_data.errors import BadInput
from magvla_data.record.episode import EpisodeOrigin
from magvla_data.record.intervention import InterventionEpisode, Takeover
from magvla_data.record.session import Session
from magvla_data.record.sim_streams import LeadInBuffer
from magvla_data.record.sink import command_payload, haptic_payload, manipulator_payload, policy_command_messages
from magvla_data.rig.interfaces import Camera, CameraFrame, DeviceLostError, Manipulator
from magvla_data.teleop import ArmMapping, ArmMappingConfig, send


class _LockedSink:
    """The current target of the streams (the lead-in buffer, then the episode's sink), shared by two threads."""

    def __init__(self, buffer: LeadInBuffer) -> None:
        self.lock = threading.Lock()
        self.target: Any = buffer

    def json(self, topic: str, payload: dict[str, Any], seq: int = 0) -> None:
        with self.lock:
            self.target.json(topic, payload, seq=seq)

    def frame(self, frame: CameraFrame) -> None:
        with self.lock:
            self.target.frame(frame)


class ClutchHandover:
    """The operator's side of a hardware rollout with corrections (module docstring).

    Args:
        session: The corrections session (backend hardware), opened with an owner.
        manipulators: Both uMp drivers (left, right).
        haptics: Both Touch devices (``read`` the newest sample, ``drain`` every sample since the last drain).
        mappings: Both arms' haptic mappings and limits (the rig config's); an arm whose ``clutch_button`` is 0
            (always engaged in teleoperation) is never handed over.
        camera: The microscope; read on this object's own thread from ``start`` to ``close``.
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
        jpeg_quality: int = 85,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if substeps < 1:
            raise BadInput(f"substeps must be >= 1, got {substeps!r}")
        self.session, self.manipulators, self.haptics = session, manipulators, haptics
        self.mapping_configs = mappings
        self.camera, self.origin, self.policy_name = camera, origin, policy_name
        self.substeps, self.release_s, self.jpeg_quality = substeps, release_s, jpeg_quality
        self.clock_ns = clock_ns
        self.buffer = LeadInBuffer(lead_in_s)
        self.sink = _LockedSink(self.buffer)
        self.mappings: list[ArmMapping | None] = [None, None]  # an arm's mapping while its clutch is down
        self.episode: InterventionEpisode | None = None
        self.episodes: list[int] = []  # indices of the episodes recorded
        self._last_held_ns = 0
        self._last_report = [-1, -1]
        self._frame: CameraFrame | None = None
        self._frame_ready = threading.Condition()
        self._stop = threading.Event()
        self._camera_error: BaseException | None = None
        self._thread = threading.Thread(target=self._camera_loop, name="magvla-camera", daemon=True)

    # -- camera ------------------------------------------------------------------------------------------------
    def start(self) -> ClutchHandover:
        self._thread.start()
        return self

    def _camera_loop(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.camera.read()
            except DeviceLostError as exc:
                self._camera_error = exc
                with self._frame_ready:
                    self._frame_ready.notify_all()
                return
            self.sink.frame(frame)
            with self._frame_ready:
                self._frame = frame
                self._frame_ready.notify_all()

    def latest_frame(self, timeout_s: float = 2.0) -> CameraFrame:
        """The camera's newest frame (waits for the first); DeviceLostError when the camera is gone."""
        with self._frame_ready:
            if self._frame is None and self._camera_error is None:
                self._frame_ready.wait(timeout_s)
            if self._camera_error is not None:
                raise DeviceLostError(str(self._camera_error))
            if self._frame is None:
                raise DeviceLostError(f"camera: no frame in {timeout_s:g} s")
            return self._frame

    # -- one teleop tick -----------------------------------------------------------------------------------
    def tick(self, dt_s: float) -> tuple[bool, bool]:
        """Read both clutches, move the arms the operator holds, record; whether each arm is the operator's."""
        if self._camera_error is not None:
            raise DeviceLostError(str(self._camera_error))
        now = self.clock_ns()
        held = []
        for arm, name in enumerate(ARMS):
            sample = self.haptics[arm].read()
            for s in self.haptics[arm].drain():
                self.sink.json(f"/haptic/{name}", haptic_payload(s, s.host_ns), seq=s.seq)
            config = self.mapping_configs[arm]
            down = bool(sample.buttons & config.clutch_button) if config.clutch_button else False
            manip = self.manipulators[arm]
            if down and self.mappings[arm] is None:  # the press: the arm is the operator's from this tick
                manip.stop()
                self.mappings[arm] = ArmMapping.start(config, manip.read().position_ticks)
                self._takeover(now, arm)
            elif not down and self.mappings[arm] is not None:  # released: back to the policy
                self.mappings[arm] = None
                manip.stop()
                if self.episode is not None:
                    self.episode.sink.event(now, "handback", arm=name)
            mapping = self.mappings[arm]
            if mapping is not None:
                cmd = mapping.update(sample.position_mm, sample.buttons, dt_s)
                send(manip, config, cmd)
                self.sink.json(f"/command/{name}", command_payload(cmd, now))
            report = manip.read()
            if report.seq != self._last_report[arm]:
                self._last_report[arm] = report.seq
                self.sink.json(f"/manipulator/{name}", manipulator_payload(report, report.host_ns), seq=report.seq)
            held.append(mapping is not None)
        if any(held):
            self._last_held_ns = now
        elif self.episode is not None and now - self._last_held_ns >= self.release_s * 1e9:
            self.end("complete", None)
        return held[0], held[1]

    def commanded(self, state_ticks: np.ndarray, targets_ticks: np.ndarray, arms: Sequence[int]) -> None:
        """The policy's commands (targets (n, 2) for ``arms``) into the streams."""
        for topic, payload in policy_command_messages(state_ticks, targets_ticks, self.clock_ns(), tuple(arms)):
            self.sink.json(topic, payload)

    # -- episodes ------------------------------------------------------------------------------------------
    def _takeover(self, now: int, arm: int) -> None:
        name = ARMS[arm]
        if self.episode is not None:
            self.episode.sink.event(now, "takeover", trigger="clutch", detail=f"{name} clutch pressed", arms=[name])
            return
        takeover = Takeover(now, "clutch", f"{name} clutch pressed", (name,), self.policy_name)
        with self.sink.lock:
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
        with self.sink.lock:
            episode, self.episode = self.episode, None
            self.sink.target = self.buffer
        if episode is not None:
            entry = episode.finish(status, reason, self.clock_ns())
            self.episodes.append(entry.index)

    def close(self, status: str = "complete", reason: str | None = None) -> None:
        """Stop the camera thread and finish an open episode (idempotent)."""
        self._stop.set()
        if self._thread.is_alive():
            with contextlib.suppress(Exception):
                self._thread.join(timeout=2.0)
        self.end(status, reason)
