"""One episode's lifecycle, shared by every recorder: the simulated and hardware ``record`` and the rollouts that
record corrections.

    RecordingEpisode(session, origin, start_host_ns, ...)
        ──► manifest entry ``recording`` ──► file with ``magvla.episode`` (origin.metadata) ──► sink
        ──► ``episode_start`` event
    .sink       frames, topics and events while it runs
    .abort      the ``abort`` event of a fault (then ``finish(status="aborted")``)
    .finish     ``episode_end`` event ──► sink drained ──► ``magvla.episode_end`` record, index, fsync
                ──► manifest entry finished; a full disk leaves the file ``recording`` (recoverable), named
    .abandon    while handling a failure: the file stays as far as it got, ``recording``; the next open recovers it

As a context manager an episode ends itself on every path: finished ``complete`` when the block ends without
``finish``; a lost device finishes it ``aborted`` with the device's message; Ctrl-C or any other error finishes
it ``aborted`` naming what stopped it (the error goes on); a full disk leaves it ``recording`` (recoverable).

``EpisodeOrigin`` is what the ``magvla.episode`` metadata says of where an episode comes from (task, operator,
backend, units, rig configuration, clocks); ``EpisodeOrigin.simulated`` and ``EpisodeOrigin.hardware`` build it
from a rig's configuration, so that every recorder writes the same fields the same way.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import math
import time
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, ClassVar, Self

from magvla_data import __version__
from magvla_data.contract import RECORD_QUALITY, check_task
from magvla_data.errors import ConfigError
from magvla_data.record.session import EpisodeEntry, Session
from magvla_data.record.sink import RecordSink
from magvla_data.record.writer import (
    FLUSH_INTERVAL_S,
    FORMAT_VERSION,
    REALTIME_FLUSH_INTERVAL_S,
    DiskFullError,
    EpisodeWriter,
)
from magvla_data.rig.config import RigConfig, rig_config_dict
from magvla_data.rig.interfaces import DeviceLostError


@dataclass(frozen=True)
class RecordConfig:
    """What a recording is asked for on any rig; the simulated rig's and the lab rig's recorders extend it.

    Args:
        task: The task recorded: A, B or C.
        episodes: Episodes to record (None: one on the simulated rig; on the lab rig the session ends at q, or once
            this many are kept: complete or timeout, a re-recorded one does not count).
        operator: Who operates, recorded with every episode (None: "scripted" on the simulated rig, "unknown" on
            the lab rig).
        max_duration_s: Longest episode, s (it then ends by itself, a timeout).
        jpeg_quality: JPEG quality of the stored microscope frames.
    """

    DEFAULT_OPERATOR: ClassVar[str] = "unknown"

    task: str = "A"
    episodes: int | None = None
    operator: str | None = None
    max_duration_s: float = 60.0
    jpeg_quality: int = RECORD_QUALITY

    def __post_init__(self) -> None:
        check_task(self.task, "task")
        if self.episodes is not None and self.episodes < 1:
            raise ConfigError(f"--episodes must be >= 1, got {self.episodes!r}")
        if self.operator is not None and not self.operator.strip():
            raise ConfigError("--operator must name someone, got an empty name")
        if not math.isfinite(self.max_duration_s) or self.max_duration_s <= 0:
            raise ConfigError(f"--max-duration must be a finite number of seconds > 0, got {self.max_duration_s!r}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"--jpeg-quality must be in 1..100, got {self.jpeg_quality!r}")

    @property
    def operator_name(self) -> str:
        """The operator recorded: ``operator``, or this rig's default."""
        return self.operator if self.operator is not None else self.DEFAULT_OPERATOR


@dataclass(frozen=True)
class EpisodeOrigin:
    """Where an episode comes from, as its ``magvla.episode`` metadata records it.

    Args:
        task: "A", "B" or "C".
        operator: Who drove it (``scripted:<style>`` on the simulated rig).
        backend: ``sim``, ``sim-realtime`` or ``hardware``.
        um_per_tick: Manipulator scale, µm per tick (positions are recorded in ticks).
        rig_config: The rig's configuration, JSON-ready.
        clock_offsets: How the master clock relates to wall time (and to the simulation or the camera).
    """

    task: str
    operator: str | None
    backend: str
    um_per_tick: float
    rig_config: dict[str, Any]
    clock_offsets: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def simulated(
        cls, rig_config: Any, operator: str, master_ns: int, realtime: bool = False, sim_minus_master_ns: int = 0
    ) -> EpisodeOrigin:
        """An episode of the simulated rig (``rig_config``: its ``SimRigConfig``; ``master_ns``: the master clock)."""
        return cls(
            task=rig_config.task,
            operator=operator,
            backend="sim-realtime" if realtime else "sim",
            um_per_tick=rig_config.manipulator.um_per_tick,
            rig_config=dataclasses.asdict(rig_config),
            clock_offsets={
                "wall_minus_master_ns": time.time_ns() - master_ns,
                "master_clock": "time.monotonic_ns" if realtime else "simulated",
                "sim_minus_master_ns": sim_minus_master_ns,
            },
        )

    @classmethod
    def hardware(
        cls, config: RigConfig, task: str, operator: str | None, master_ns: int | None = None
    ) -> EpisodeOrigin:
        """An episode of the lab rig: master clock ``time.monotonic_ns``, camera stamps on CLOCK_MONOTONIC; or, with
        ``master_ns`` (a rig of simulated parts on a simulated clock), the simulated clock's now."""
        simulated = master_ns is not None
        master = master_ns if master_ns is not None else time.monotonic_ns()
        return cls(
            task=task,
            operator=operator,
            backend="hardware",
            um_per_tick=config.um_per_tick,
            rig_config=rig_config_dict(config),
            clock_offsets={
                "wall_minus_master_ns": time.time_ns() - master,
                "master_clock": "simulated" if simulated else "time.monotonic_ns",
                "camera_clock": "simulated" if simulated else "CLOCK_MONOTONIC",
            },
        )

    def metadata(self, episode_index: int, seed: int | None, start_host_ns: int, **extra: Any) -> dict[str, Any]:
        """The ``magvla.episode`` record (``extra``: fields of a special kind of episode, e.g. an intervention)."""
        return {
            "format_version": FORMAT_VERSION,
            "episode_index": episode_index,
            "task": self.task,
            "operator": self.operator,
            "seed": seed,
            "backend": self.backend,
            "software_version": __version__,
            "position_unit": "tick",
            "um_per_tick": self.um_per_tick,
            "rig_config": self.rig_config,
            "clock_offsets": self.clock_offsets,
            "start_host_ns": start_host_ns,
            **extra,
        }


class RecordingEpisode:
    """One episode being recorded, from its manifest entry to its end record.

    Args:
        session: The session, opened with an owner (its lock held).
        origin: What the metadata says of the episode's origin.
        start_host_ns: Master-clock time of the episode's start, ns.
        seed: The layout seed (simulated rig), else None.
        jpeg_quality: Quality of the stored frames.
        threaded: Write on the sink's own thread (real time; frames may be dropped, counted) instead of the
            caller's (simulated time: deterministic files).
        with_ground_truth: The simulated rig's ``/sim/ground_truth`` topic.
        extra_meta: Further ``magvla.episode`` fields (an intervention's).
        start_detail: Further fields of the ``episode_start`` event.
    """

    def __init__(
        self,
        session: Session,
        origin: EpisodeOrigin,
        start_host_ns: int,
        seed: int | None = None,
        jpeg_quality: int = RECORD_QUALITY,
        threaded: bool = False,
        with_ground_truth: bool = False,
        extra_meta: dict[str, Any] | None = None,
        start_detail: dict[str, Any] | None = None,
    ) -> None:
        self.session = session
        self.origin = origin
        self.start_ns = start_host_ns
        self.camera_stalls = 0
        self.entry: EpisodeEntry = session.begin(origin.task, seed, start_host_ns, operator=origin.operator)
        meta = origin.metadata(self.entry.index, seed, start_host_ns, **(extra_meta or {}))
        flush_s = REALTIME_FLUSH_INTERVAL_S if threaded else FLUSH_INTERVAL_S  # threaded: on the wall clock
        self.writer = EpisodeWriter(
            session.path_of(self.entry), meta, with_ground_truth=with_ground_truth, flush_interval_s=flush_s
        )
        self.sink = RecordSink(self.writer, threaded=threaded, jpeg_quality=jpeg_quality)
        self._ended = False
        self.sink.event(start_host_ns, "episode_start", task=origin.task, **(start_detail or {}))

    @property
    def frames(self) -> int:
        return self.writer.frames

    @property
    def finished(self) -> bool:
        """Whether ``finish`` (or ``abandon``) has ended the episode."""
        return self._ended

    def __enter__(self) -> Self:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if self._ended:
            return
        now = time.monotonic_ns() if self.sink.threaded else max(self.start_ns, self._last_host_ns())
        if exc is None:
            self.finish("complete", None, now)
        elif isinstance(exc, DiskFullError) or (isinstance(exc, OSError) and exc.errno == errno.ENOSPC):
            self.abandon()
            self.mark_disk_full()
        else:
            if isinstance(exc, DeviceLostError):
                reason = str(exc)
                with contextlib.suppress(Exception):
                    self.abort(now, reason)
            elif isinstance(exc, KeyboardInterrupt):
                reason = "interrupted (Ctrl-C)"
            else:
                reason = f"recorder stopped unexpectedly ({type(exc).__name__})"
            try:
                self.finish("aborted", reason, now)
            except Exception:  # noqa: BLE001 - the original error goes on; what reached the disk is recoverable
                self.abandon()

    def _last_host_ns(self) -> int:
        last = self.sink.last_host_ns
        return last if last is not None else self.start_ns

    def abort(self, host_ns: int, reason: str) -> None:
        """Mark a fault in ``/events``; finish the episode ``aborted`` with the same reason afterwards."""
        self.sink.event(host_ns, "abort", reason=reason)

    def finish(
        self,
        status: str,
        reason: str | None,
        end_host_ns: int,
        duration_s: float | None = None,
        summary: dict[str, Any] | None = None,
    ) -> EpisodeEntry:
        """End the episode: its last event, the end record, the manifest entry. Returns the entry.

        ``duration_s`` defaults to the master-clock time since the start. A full disk leaves the file and its entry
        ``recording`` with the reason (what reached the disk is recoverable) and raises ``DiskFullError``.
        """
        duration_s = (end_host_ns - self.start_ns) / 1e9 if duration_s is None else duration_s
        self._ended = True
        summary = self._end_summary(summary)
        self.sink.event(end_host_ns, "episode_end", status=status, reason=reason)
        try:
            self.sink.close()
            self.writer.close(
                {
                    "status": status,
                    "reason": reason,
                    "end_host_ns": end_host_ns,
                    "frames": self.writer.frames,
                    "dropped_frames": self.sink.dropped_frames,
                    "camera_stalls": self.camera_stalls,
                    "stalls": self.sink.stalls,
                    "summary": summary,
                }
            )
        except OSError as exc:
            self.writer.abandon()
            if exc.errno == errno.ENOSPC:
                self.mark_disk_full()
                raise DiskFullError(errno.ENOSPC, "disk full", str(self.writer.path)) from exc
            raise
        self.session.finish(
            self.entry,
            status,
            reason,
            frames=self.writer.frames,
            end_host_ns=end_host_ns,
            duration_s=duration_s,
            **({"summary": summary} if summary is not None else {}),
        )
        self._finished(duration_s)
        return self.entry

    # -- hooks of a special kind of episode ------------------------------------------------------------------
    def _end_summary(self, summary: dict[str, Any] | None) -> dict[str, Any] | None:
        """The summary kept in the end record and the manifest."""
        return summary

    def _finished(self, duration_s: float) -> None:
        """Called once the episode is finished in the manifest."""

    def abandon(self) -> None:
        """Leave the file as far as it got, ``recording`` (the next open recovers it); used while handling a failure."""
        self._ended = True
        with contextlib.suppress(Exception):  # we are already handling a failure
            self.sink.close()
        self.writer.abandon()

    def mark_disk_full(self) -> None:
        """Leave the entry ``recording`` (what reached the disk is recoverable) with the reason, if it can be saved."""
        with contextlib.suppress(OSError):
            reason = "the disk filled up while recording"
            self.session.finish(self.entry, "recording", reason, frames=self.writer.frames)
