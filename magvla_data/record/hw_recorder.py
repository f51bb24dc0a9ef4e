"""``magvla record --backend hardware``: teleoperation on the lab rig, recorded crash-safely.

Threads (one master clock, ``time.monotonic_ns()``):

    Touch servo (SDK, ~1 kHz)  ─► samples kept per device ─┐
    camera thread (30 Hz)      ─► frames ──────────────────┼─► RecordSink (writer thread) ─► episode_NNNNNN.mcap
    control loop (control_hz)  ─► teleop mapping ─► take_step to both uMp; commands, uMp reports, keys ─┘

The control loop runs whether or not an episode is being recorded (the operator can reposition between episodes
with the clutch). Keys: ``s`` start an episode, ``n`` end it and start the next, ``r`` re-record (the current one is
kept, marked aborted "re-recorded"), ``e`` end it, ``q`` quit. The configured Touch button toggles start/end.
A lost device stops both manipulators at once, keeps the episode marked aborted and ends the session.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from magvla_data.contract import ARMS, STALL_S, TASKS
from magvla_data.errors import ConfigError
from magvla_data.pacing import FixedRate
from magvla_data.record.episode import EpisodeOrigin, RecordingEpisode
from magvla_data.record.session import Session
from magvla_data.record.sink import command_payload, force_payload, haptic_payload, manipulator_payload
from magvla_data.rig.hardware import HardwareRig
from magvla_data.rig.interfaces import DeviceLostError, KeySource

KEYS_HELP = "keys: [s] start  [n] next  [r] re-record  [e] end episode  [q] quit"


@dataclass(frozen=True)
class HardwareRecordConfig:
    """A recording on the lab rig.

    Args:
        task: "A", "B" or "C".
        operator: Who operates (recorded).
        max_duration_s: An episode ends by itself after this long, s.
        jpeg_quality: JPEG quality of the stored frames.
    """

    task: str = "A"
    operator: str = "unknown"
    max_duration_s: float = 120.0
    jpeg_quality: int = 85

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ConfigError(f"task must be A, B or C, got {self.task!r}")
        if not math.isfinite(self.max_duration_s) or self.max_duration_s <= 0:
            raise ConfigError(f"--max-duration must be a finite number of seconds > 0, got {self.max_duration_s!r}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"--jpeg-quality must be in 1..100, got {self.jpeg_quality!r}")


class _Episode(RecordingEpisode):
    """The episode being recorded, with the loop's per-episode counters."""

    def __init__(self, session: Session, rig: HardwareRig, cfg: HardwareRecordConfig) -> None:
        now = time.monotonic_ns()
        origin = EpisodeOrigin.hardware(rig.config, cfg.task, cfg.operator)
        super().__init__(session, origin, now, jpeg_quality=cfg.jpeg_quality, threaded=True)
        self.last_frame_ns = now
        self.in_stall = False
        self.last_report = [-1, -1]
        self.timed_out = False


def record_hardware_session(
    out: Path,
    rig: HardwareRig,
    cfg: HardwareRecordConfig,
    keys: KeySource,
    on_status: Callable[[str], None] = lambda _msg: None,
    live: Any = None,
) -> Session:
    """Run the control loop and record episodes until ``q`` (or a lost device). Returns the session (closed).

    The session is locked while the loop runs: another recorder, ``recover`` or ``label-phases`` is refused.
    """
    with Session.open(out, backend="hardware", owner="magvla record") as session:
        return _record_loop(session, rig, cfg, keys, on_status, live)


def _record_loop(
    session: Session,
    rig: HardwareRig,
    cfg: HardwareRecordConfig,
    keys: KeySource,
    on_status: Callable[[str], None],
    live: Any,
) -> Session:
    touch = rig.haptics  # the Touch devices drive the arms: a rig opened without them is refused here
    teleop = rig.teleop
    assert teleop is not None  # opened with the Touch devices, so with their teleop loop
    period_ns = int(1e9 / rig.config.control_hz)
    episode: _Episode | None = None
    lock = threading.Lock()
    stop = threading.Event()
    camera_error: list[BaseException] = []

    def camera_loop() -> None:
        while not stop.is_set():
            try:
                frame = rig.camera.read()
            except DeviceLostError as exc:
                camera_error.append(exc)
                return
            with lock:
                if episode is not None:
                    episode.last_frame_ns = frame.host_ns
                    episode.sink.frame(frame)
            if live is not None:
                live.frame(frame)

    camera_thread = threading.Thread(target=camera_loop, name="magvla-camera", daemon=True)
    camera_thread.start()
    on_status(KEYS_HELP)
    button_was_down = False
    rate = FixedRate(period_ns)  # after a stall, the missed ticks are dropped, never sent back to back
    dropped_seen = 0
    try:
        while True:
            rate.wait()
            if camera_error:
                raise camera_error[0]
            tick = teleop.tick(period_ns / 1e9)
            host = time.monotonic_ns()
            key = keys.poll()
            button = rig.config.episode_button
            down = bool(button and any(s.buttons & button for s in tick.haptic))
            if down and not button_was_down:
                key = "e" if episode is not None else "s"
            button_was_down = down
            with lock:
                ep = episode
            forces = rig.render_forces(tick, recording=ep is not None)
            if ep is not None:
                if rate.dropped > dropped_seen:  # the loop stalled: say how many commands were never sent
                    ep.sink.event(host, "control_stall", dropped_ticks=rate.dropped - dropped_seen)
                for arm, name in enumerate(ARMS):
                    force, wall = forces[arm]
                    ep.sink.json(f"/haptic_force/{name}", force_payload(force, tick.commands[arm].engaged, wall, host))
                    for sample in touch.devices[arm].drain():
                        ep.sink.json(f"/haptic/{name}", haptic_payload(sample, sample.host_ns), seq=sample.seq)
                    ep.sink.json(f"/command/{name}", command_payload(tick.commands[arm], host))
                    report = rig.manipulators[arm].read()
                    if report.seq != ep.last_report[arm]:
                        ep.last_report[arm] = report.seq
                        ep.sink.json(
                            f"/manipulator/{name}", manipulator_payload(report, report.host_ns), seq=report.seq
                        )
                stalled = host - ep.last_frame_ns > STALL_S * 1e9
                if stalled and not ep.in_stall:
                    ep.camera_stalls += 1
                    ep.sink.event(host, "camera_stall", since_ns=ep.last_frame_ns)
                ep.in_stall = stalled
                if host - ep.start_ns >= cfg.max_duration_s * 1e9 and key is None:
                    key, ep.timed_out = "n", True
            else:
                for device in touch.devices:
                    device.drain()
            dropped_seen = rate.dropped
            if key in ("e", "n", "r", "q") and ep is not None:
                status, reason = ("aborted", "re-recorded by the operator") if key == "r" else ("complete", None)
                if ep.timed_out and key == "n":
                    status, reason = "timeout", f"--max-duration {cfg.max_duration_s:g} s reached"
                with lock:
                    episode = None
                ep.finish(status, reason, time.monotonic_ns())
                on_status(f"episode {ep.entry.index} {status} ({ep.writer.frames} frames)")
            if key in ("s", "n", "r") and episode is None:
                new = _Episode(session, rig, cfg)
                with lock:
                    episode = new
                on_status(f"recording episode {new.entry.index} (task {cfg.task})")
            if key == "q":
                return session
    except DeviceLostError as exc:
        rig.zero_forces()
        teleop.stop_all()
        with lock:
            ep, episode = episode, None
        if ep is not None:
            ep.abort(time.monotonic_ns(), str(exc))
            ep.finish("aborted", str(exc), time.monotonic_ns())
        on_status(f"stopped: {exc}")
        raise
    finally:
        rig.zero_forces()
        stop.set()
        camera_thread.join(timeout=2.0)
        with lock:
            ep, episode = episode, None
        if ep is not None:  # an unexpected error: keep what was recorded
            with contextlib.suppress(Exception):
                ep.finish("aborted", "recorder stopped unexpectedly", time.monotonic_ns())
