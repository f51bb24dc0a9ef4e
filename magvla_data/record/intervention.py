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

from magvla_data.record.curation import MIN_KEPT_S, CurationError, decide
from magvla_data.record.episode import EpisodeOrigin, RecordingEpisode
from magvla_data.record.session import Session
from magvla_data.record.streams import LeadInBuffer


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


class InterventionEpisode(RecordingEpisode):
    """One intervention episode being written, started from the lead-in buffer (the lifecycle of ``episode.py``).

    Args:
        session: The corrections session, opened with an owner (its lock held).
        buffer: What was recorded before the takeover (emptied into the file).
        takeover: The takeover.
        origin: The episode's origin (task, operator, backend, rig configuration, clocks).
        jpeg_quality: Quality of the stored frames.
        with_ground_truth: Simulated rig (``/sim/ground_truth``).
        seed: The layout seed (simulated rig).
        threaded: Write on the sink's own thread (real time; frames may be dropped, counted) instead of the
            caller's (simulated time, deterministic files).
        extra_meta: Further ``magvla.episode`` fields (an imported episode's origin).
    """

    def __init__(
        self,
        session: Session,
        buffer: LeadInBuffer,
        takeover: Takeover,
        origin: EpisodeOrigin,
        jpeg_quality: int,
        with_ground_truth: bool,
        seed: int | None = None,
        threaded: bool = False,
        extra_meta: dict[str, Any] | None = None,
    ) -> None:
        start_ns = buffer.start_ns if buffer.start_ns is not None else takeover.host_ns
        self.takeover = takeover
        at_s = (takeover.host_ns - start_ns) / 1e9
        extra = {
            **(extra_meta or {}),
            "intervention": True,
            "takeover": {**dataclasses.asdict(takeover), "arms": list(takeover.arms), "at_s": round(at_s, 4)},
        }
        super().__init__(
            session,
            origin,
            start_ns,
            seed=seed,
            jpeg_quality=jpeg_quality,
            threaded=threaded,
            with_ground_truth=with_ground_truth,
            extra_meta=extra,
            start_detail={"seed": seed, "intervention": True},
        )
        buffer.replay(self.sink)
        self.sink.event(
            takeover.host_ns, "takeover", trigger=takeover.trigger, detail=takeover.detail, arms=list(takeover.arms)
        )

    @property
    def takeover_s(self) -> float:
        return (self.takeover.host_ns - self.start_ns) / 1e9

    def _end_summary(self, summary: dict[str, Any] | None) -> dict[str, Any]:
        return {**(summary or {}), "takeover_s": round(self.takeover_s, 4), "trigger": self.takeover.trigger}

    def _finished(self, duration_s: float) -> None:
        """Trim the kept span to the operator's part."""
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
