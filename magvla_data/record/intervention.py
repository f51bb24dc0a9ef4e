"""Intervention episodes: an operator's correction of a policy, recorded as an episode of its own.

    rollout ──► LeadInBuffer (the last lead_in_s of every stream, in memory) ──► takeover
      ──► InterventionEpisode: a new episode in the corrections session, opened with the buffered lead-in, then
          everything live until the operator finishes ──► end record, manifest ──► curation trim at the takeover

The episode's metadata carries ``intervention: true`` and a ``takeover`` object (``at_s`` from the episode
start, ``trigger``, ``policy``, ``arms``); the ``takeover`` event marks the moment in ``/events``. Commands
before it are the policy's, after it the operator's. The lead-in stays in the file for review (``magvla
inspect``, ``report``), and a curation ``trim`` from the takeover to the end is recorded beside it, so that
label-phases and build-dataset use only the operator's part: the lead-in is the policy's own motion, which is
what the correction is there to replace. Clearing that trim (``magvla episodes RAW2 trim N --start 0``) puts the
lead-in back. A takeover shorter than ``curation.MIN_KEPT_S`` is kept untrimmed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from dataclasses import dataclass
from typing import Any

from magvla_data import __version__
from magvla_data.curation import MIN_KEPT_S, CurationError, decide
from magvla_data.record.session import EpisodeEntry, Session
from magvla_data.record.sim_streams import LeadInBuffer
from magvla_data.record.sink import RecordSink
from magvla_data.record.writer import FORMAT_VERSION, EpisodeWriter


@dataclass(frozen=True)
class Takeover:
    """Who took over, when and why.

    Args:
        host_ns: Master-clock time of the takeover, ns.
        trigger: Why (``stall``, ``out_of_distribution``, ``clipped``, ``clutch``), with details in ``detail``.
        detail: One line in words.
        arms: The arms handed to the operator (``left``, ``right``).
        policy: The policy run (path) that was in control.
    """

    host_ns: int
    trigger: str
    detail: str
    arms: tuple[str, ...]
    policy: str


class InterventionEpisode:
    """One intervention episode being written; ``open`` starts it from the lead-in buffer.

    Args:
        session: The corrections session, opened with an owner (its lock held).
        buffer: What was recorded before the takeover (emptied into the file).
        takeover: The takeover.
        meta: The episode's ``magvla.episode`` metadata except ``episode_index``, ``format_version``,
            ``software_version``, ``start_host_ns`` (filled in here) and the intervention fields.
        jpeg_quality: Quality of the stored frames.
        with_ground_truth: Simulated rig (``/sim/ground_truth``).
        seed: The layout seed (simulated rig).
        threaded: Write on the sink's own thread (real time; frames may be dropped, counted) instead of the
            caller's (simulated time, deterministic files).
    """

    def __init__(
        self,
        session: Session,
        buffer: LeadInBuffer,
        takeover: Takeover,
        meta: dict[str, Any],
        jpeg_quality: int,
        with_ground_truth: bool,
        seed: int | None = None,
        threaded: bool = False,
    ) -> None:
        start_ns = buffer.start_ns if buffer.start_ns is not None else takeover.host_ns
        self.session = session
        self.start_ns = start_ns
        self.takeover = takeover
        self.entry: EpisodeEntry = session.begin(meta["task"], seed, start_ns, operator=meta.get("operator"))
        at_s = (takeover.host_ns - start_ns) / 1e9
        full = {
            **meta,
            "format_version": FORMAT_VERSION,
            "episode_index": self.entry.index,
            "seed": seed,
            "software_version": __version__,
            "start_host_ns": start_ns,
            "intervention": True,
            "takeover": {**dataclasses.asdict(takeover), "arms": list(takeover.arms), "at_s": round(at_s, 4)},
        }
        self.writer = EpisodeWriter(session.path_of(self.entry), full, with_ground_truth=with_ground_truth)
        self.sink = RecordSink(self.writer, threaded=threaded, jpeg_quality=jpeg_quality)
        self.sink.event(start_ns, "episode_start", task=meta["task"], seed=seed, intervention=True)
        buffer.replay(self.sink)
        self.sink.event(
            takeover.host_ns, "takeover", trigger=takeover.trigger, detail=takeover.detail, arms=list(takeover.arms)
        )

    @property
    def takeover_s(self) -> float:
        return (self.takeover.host_ns - self.start_ns) / 1e9

    def finish(self, status: str, reason: str | None, end_host_ns: int, summary: dict[str, Any]) -> EpisodeEntry:
        """Close the file, finish the manifest entry, trim the kept span to the operator's part."""
        duration_s = (end_host_ns - self.start_ns) / 1e9
        summary = {**summary, "takeover_s": round(self.takeover_s, 4), "trigger": self.takeover.trigger}
        self.sink.event(end_host_ns, "episode_end", status=status)
        self.sink.close()
        self.writer.close(
            {
                "status": status,
                "reason": reason,
                "end_host_ns": end_host_ns,
                "frames": self.writer.frames,
                "dropped_frames": self.sink.dropped_frames,
                "camera_stalls": 0,
                "summary": summary,
            }
        )
        self.session.finish(
            self.entry,
            status,
            reason,
            frames=self.writer.frames,
            end_host_ns=end_host_ns,
            duration_s=duration_s,
            summary=summary,
        )
        if self.takeover_s > 0 and duration_s - self.takeover_s >= MIN_KEPT_S:
            with contextlib.suppress(CurationError):  # the episode is kept whole if the trim cannot be made
                decide(
                    self.session.root,
                    self.entry.index,
                    "trim",
                    episodes={self.entry.index: duration_s},
                    start_s=self.takeover_s,
                    now=time.time,
                )
        return self.entry

    def abandon(self) -> None:
        """Leave the file as far as it got (``magvla recover`` rebuilds it); used while handling a failure."""
        with contextlib.suppress(Exception):
            self.sink.close()
        self.writer.abandon()
