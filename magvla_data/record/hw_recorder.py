"""``magvla record``'s one recording loop (``record_episodes``): teleoperation on the lab rig, recorded crash-safely;
``--backend sim`` runs the same loop over the simulator's devices (``sim_recorder.py``).

Threads (one master clock, ``time.monotonic_ns()``; or, on a rig whose every part is simulated, a ``SteppedClock``:
no simulator or camera thread, both stepped by the loop's own waits, on the wall's time or, ``SimulatedClock``, in
simulated time as fast as the CPU goes):

    Touch servo (SDK, ~1 kHz)  ─► samples kept per device ─┐
    CameraThread (30 Hz)       ─► frames ──────────────────┼─► StreamLogger ─► RecordSink (writer thread) ─► .mcap
    control loop (control_hz)  ─► teleop mapping ─► take_step to both uMp; commands, uMp reports, keys ─┘

The devices are the rig's (``HardwareRig``): real drivers, or simulated ones where rig.yaml says ``simulated``
(``rig/simulated.py``), behind the same interfaces; the loop and what it logs (``record/streams.py``) are the
same code either way.

The control loop runs whether or not an episode is being recorded (the operator can reposition between episodes
with the clutch). Keys: ``s`` start an episode, ``n`` end it and start the next, ``r`` re-record (the current one is
kept, marked aborted "re-recorded"), ``e`` end it, ``q`` quit. The configured Touch button toggles start/end.
A lost device stops both manipulators at once, keeps the episode marked aborted and ends the session; Ctrl-C or
any other error ends the episode (``aborted``, the cause named) and stops the arms the same way.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from magvla_data.errors import ConfigError
from magvla_data.pacing import FixedRate
from magvla_data.record.episode import EpisodeOrigin, RecordConfig, RecordingEpisode
from magvla_data.record.session import Session
from magvla_data.record.streams import StreamLogger, SwitchSink, ground_truth
from magvla_data.rig.camera_thread import CameraThread
from magvla_data.rig.hardware import HardwareRig
from magvla_data.rig.interfaces import DeviceLostError, KeySource

KEYS_HELP = "keys: [s] start  [n] next  [r] re-record  [e] end episode  [q] quit"


@dataclass(frozen=True)
class HardwareRecordConfig(RecordConfig):
    """A recording on the lab rig: ``RecordConfig``'s fields; the operator defaults to "unknown", and without
    ``episodes`` the session ends at ``q``."""


class RecordedEpisode(RecordingEpisode):
    """An episode the loop records: whether it reached ``--max-duration``, and the control ticks a stalled loop
    dropped while it was open."""

    def __init__(self, session: Session, rig: HardwareRig, cfg: RecordConfig) -> None:
        now = rig.clock.now_ns()
        sim = rig.simulator  # a rig with simulated parts also records the simulator's truth, and its layout seed
        self.rig, self.dropped_ticks, self.timed_out = rig, 0, False
        detail: dict[str, Any] = {}
        if session.backend.startswith("sim") and sim is not None:  # magvla record --backend sim
            style = sim.operator.style.name
            origin = EpisodeOrigin.simulated(
                sim.rig.config, f"{cfg.operator_name}:{style}", now, not rig.clock.simulated, sim.rig.clock.now_ns - now
            )
            detail = {"seed": sim.seed, "style": style}
        else:
            origin = EpisodeOrigin.hardware(
                rig.config, cfg.task, cfg.operator_name, now if rig.clock.simulated else None
            )
        super().__init__(
            session,
            origin,
            now,
            seed=sim.seed if sim is not None else None,
            jpeg_quality=cfg.jpeg_quality,
            threaded=not rig.clock.simulated,  # in simulated time the writer keeps the loop's pace: nothing dropped
            with_ground_truth=sim is not None,
            start_detail=detail,
        )

    def _end_summary(self, summary: dict[str, Any] | None) -> dict[str, Any] | None:
        """A rig with a simulator adds its summary of the scene (engaged, delivered, when) to the end record."""
        sim = self.rig.simulator
        if summary is not None or sim is None:
            return summary
        with sim.lock:
            return sim.summary(self.frames)


class _Nowhere:
    """Where the streams go between episodes (the live view still gets the frames)."""

    def json(self, topic: str, payload: dict[str, Any], seq: int = 0, device_time_s: float | None = None) -> None:
        pass

    def frame(self, frame: Any) -> None:
        pass

    def event(self, host_ns: int, kind: str, **detail: Any) -> None:
        pass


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
    _check(rig, cfg)  # before the session is made
    with Session.open(out, backend="hardware", owner="magvla record") as session:
        try:
            record_episodes(session, rig, cfg, keys, on_status, live)
        except DeviceLostError as exc:
            on_status(f"stopped: {exc}")
            raise
        return session


def record_episodes(
    session: Session,
    rig: HardwareRig,
    cfg: RecordConfig,
    keys: KeySource,
    on_status: Callable[[str], None] = lambda _msg: None,
    live: Any = None,
    episodes: list[RecordedEpisode] | None = None,
) -> list[RecordedEpisode]:
    """The recording loop on ``rig`` into the open ``session`` until ``q``, ``cfg.episodes`` kept, or a lost device
    (DeviceLostError, the episode kept as aborted). Both arms are stopped on every path. Returns the episodes
    (appended to ``episodes`` as each starts, so a caller that catches the error has them too)."""
    _check(rig, cfg)
    episodes = [] if episodes is None else episodes
    try:
        _record_loop(session, rig, cfg, keys, on_status, live, episodes)
    finally:
        rig.stop_motion()
    return episodes


def _check(rig: HardwareRig, cfg: RecordConfig) -> None:
    if rig.stepped and cfg.episodes is None:
        raise ConfigError("a rig on a simulated clock records a given number of episodes: give --episodes")
    if rig.simulator is not None and rig.simulator.config.simulator.task != cfg.task:
        simulated = rig.simulator.config.simulator.task
        raise ConfigError(f"the rig config simulates task {simulated}, not --task {cfg.task}: give --task {simulated}")


def _record_loop(
    session: Session,
    rig: HardwareRig,
    cfg: RecordConfig,
    keys: KeySource,
    on_status: Callable[[str], None],
    live: Any,
    episodes: list[RecordedEpisode],
) -> None:
    touch = rig.haptics  # the Touch devices drive the arms: a rig opened without them is refused here
    teleop = rig.teleop
    assert teleop is not None  # opened with the Touch devices, so with their teleop loop
    period_ns = int(1e9 / rig.config.control_hz)
    streams = StreamLogger(rig.manipulators, touch.devices)
    nowhere = _Nowhere()
    sink = SwitchSink(nowhere)

    def on_frame(frame: Any) -> None:
        streams.frame(sink, frame)
        if live is not None:
            live.frame(frame)

    clock = rig.clock
    # after a stall, the missed ticks are dropped, never sent back to back
    rate = FixedRate(period_ns, clock.now_ns, clock.sleep)
    dropped_seen = 0
    button_was_down = False
    episode: RecordedEpisode | None = None
    kept = 0
    # the open episode ends itself on every path (ExitStack); the camera thread stops first
    with contextlib.ExitStack() as open_episode, CameraThread(rig.camera, on_frame, stepped=rig.stepped) as camera:
        on_status(KEYS_HELP)
        while True:
            rate.wait()
            camera.check()
            tick = teleop.tick(1.0 / rig.config.control_hz)
            host = clock.now_ns()
            key = keys.poll()
            button = rig.config.episode_button
            down = bool(button and any(s.buttons & button for s in tick.haptic))
            if down and not button_was_down:
                key = "e" if episode is not None else "s"
            button_was_down = down
            forces = rig.render_forces(tick, recording=episode is not None)
            if episode is not None:
                if rate.dropped > dropped_seen:  # the loop stalled: say how many commands were never sent
                    sink.event(host, "control_stall", dropped_ticks=rate.dropped - dropped_seen)
                    episode.dropped_ticks += rate.dropped - dropped_seen
                streams.teleop(sink, tick, host, forces)
                streams.reports(sink, host)
                if rig.simulator is not None:
                    with rig.simulator.lock:
                        ground_truth(sink, rig.simulator.rig, host)
                if streams.camera_stalled(sink, host):
                    episode.camera_stalls += 1
                if host - episode.start_ns >= cfg.max_duration_s * 1e9 and key is None:
                    key, episode.timed_out = "n", True
            else:
                streams.discard_haptics()
            dropped_seen = rate.dropped
            if key in ("e", "n", "r", "q") and episode is not None:
                status, reason = ("aborted", "re-recorded by the operator") if key == "r" else ("complete", None)
                if episode.timed_out and key == "n":
                    status, reason = "timeout", f"--max-duration {cfg.max_duration_s:g} s reached"
                sink.switch(nowhere)
                episode.finish(status, reason, clock.now_ns())
                open_episode.close()
                on_status(f"episode {episode.entry.index} {status} ({episode.writer.frames} frames)")
                episode = None
                kept += status != "aborted"
                if cfg.episodes is not None and kept >= cfg.episodes:
                    on_status(f"{kept} episode(s) recorded")
                    return
            if key in ("s", "n", "r") and episode is None:
                episode = open_episode.enter_context(RecordedEpisode(session, rig, cfg))
                episodes.append(episode)
                streams.resend_reports()  # the new file starts with both arms' reports
                sink.switch(episode.sink)
                on_status(f"recording episode {episode.entry.index} (task {cfg.task})")
            if key == "q":
                return
