"""Curation decisions beside the recordings: reject, accept, trim. Recorded files never change.

    RAW/
      session.json            the recorder's manifest (curation never writes it)
      curation.json           every decision, in the order made, with when it was made (written atomically)
      .curation.lock          taken while a decision is added, so two curators never lose one another's

A decision is ``reject`` (with a reason), ``accept`` (undoes a rejection) or ``trim`` (the kept span, seconds from
the episode start: ``start_s`` to ``end_s``; a trim of the whole episode clears it). The current state of an
episode is the fold of its decisions (``Curation.state``). label-phases labels only the kept span and
build-dataset leaves rejected episodes out and cuts trimmed ones; both name what they left out and why.

The file is a log, so nothing is overwritten: a rejection that was later accepted is still there, with its date.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from magvla_data.atomic import write_atomic
from magvla_data.errors import BadInput
from magvla_data.record.reader import RawEpisode

CURATION = "curation.json"
CURATION_VERSION = 1
ACTIONS = ("reject", "accept", "trim")
MIN_KEPT_S = 1.0  # a trimmed episode keeps at least this much: 10 steps at 10 Hz (history plus an action chunk)

__all__ = [
    "ACTIONS",
    "CURATION",
    "Curation",
    "CurationError",
    "Decision",
    "EpisodeState",
    "content_hash",
    "curation_lock",
    "decide",
    "trimmed",
]


class CurationError(BadInput):
    """A decision that cannot be made, or a curation file that cannot be read; names the file and the cause."""


@dataclass(frozen=True)
class Decision:
    """One curation decision.

    Args:
        episode: Episode index in the session.
        action: ``reject``, ``accept`` or ``trim``.
        at: When it was made (local time, ISO 8601 with the UTC offset).
        reason: Why (required for ``reject``).
        start_s: Kept span's start, s from the episode start (``trim``).
        end_s: Kept span's end, s from the episode start (``trim``).
    """

    episode: int
    action: str
    at: str
    reason: str | None = None
    start_s: float | None = None
    end_s: float | None = None


@dataclass(frozen=True)
class EpisodeState:
    """What the decisions say about one episode now."""

    rejected: bool = False
    reason: str | None = None
    trim: tuple[float, float] | None = None  # kept span (start_s, end_s); None keeps it all
    decided_at: str | None = None  # the latest decision's time
    history: tuple[Decision, ...] = field(default_factory=tuple)

    def to_json(self) -> dict[str, Any]:
        return {
            "rejected": self.rejected,
            "reason": self.reason,
            "trim": list(self.trim) if self.trim else None,
            "decided_at": self.decided_at,
        }


@dataclass
class Curation:
    """The decisions of one session (``Curation.load``)."""

    root: Path
    decisions: list[Decision] = field(default_factory=list)

    @classmethod
    def load(cls, root: Path) -> Curation:
        """The session's decisions (none if it has no curation file); CurationError for a damaged file."""
        path = Path(root) / CURATION
        if not path.exists():
            return cls(Path(root))
        if not path.is_file():
            raise CurationError(f"{path}: not a file (expected the session's curation decisions)")
        try:
            data = json.loads(path.read_text())
            decisions = [_checked(Decision(**d), path) for d in data["decisions"]]
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as exc:
            raise CurationError(f"{path}: not a valid curation file ({exc})") from None
        return cls(Path(root), decisions)

    def state(self, episode: int) -> EpisodeState:
        """The fold of the episode's decisions, oldest first."""
        state = EpisodeState()
        for d in self.decisions:
            if d.episode != episode:
                continue
            if d.action == "reject":
                state = replace(state, rejected=True, reason=d.reason)
            elif d.action == "accept":
                state = replace(state, rejected=False, reason=None)
            elif d.start_s is not None and d.end_s is not None:
                state = replace(state, trim=(d.start_s, d.end_s))
            else:  # a trim without a span clears the trim
                state = replace(state, trim=None)
            state = replace(state, decided_at=d.at, history=(*state.history, d))
        return state

    def save(self) -> None:
        data = {"format_version": CURATION_VERSION, "decisions": [asdict(d) for d in self.decisions]}
        write_atomic(self.root / CURATION, json.dumps(data, indent=1))


def _checked(d: Decision, path: Path) -> Decision:
    if d.action not in ACTIONS:
        raise CurationError(f"{path}: unknown action {d.action!r} (one of {', '.join(ACTIONS)})")
    if not isinstance(d.episode, int) or isinstance(d.episode, bool) or d.episode < 0:
        raise CurationError(f"{path}: episode {d.episode!r} is not an episode index")
    spans = [v for v in (d.start_s, d.end_s) if v is not None]
    if any(isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) for v in spans):
        raise CurationError(f"{path}: episode {d.episode}: trim span {d.start_s!r}..{d.end_s!r} is not two numbers")
    if len(spans) == 1 or (len(spans) == 2 and not 0 <= spans[0] < spans[1]):
        raise CurationError(
            f"{path}: episode {d.episode}: trim span {d.start_s!r}..{d.end_s!r} must be 0 <= start < end seconds"
        )
    if not isinstance(d.at, str) or (d.reason is not None and not isinstance(d.reason, str)):
        raise CurationError(f"{path}: episode {d.episode}: 'at' must be a time and 'reason' text or null")
    return d


@contextlib.contextmanager
def curation_lock(root: Path) -> Iterator[None]:
    """Held while a session's decisions (curation.json, label overrides) are written: one writer at a time."""
    fd = os.open(root / ".curation.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def decide(
    root: Path,
    episode: int,
    action: str,
    *,
    episodes: dict[int, float | None],
    reason: str | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    now: Callable[[], float] = time.time,
) -> tuple[Decision, EpisodeState]:
    """Add one decision to the session at ``root``; returns it and the episode's new state.

    ``episodes`` maps each episode index of the session to its duration (None while it is being recorded).
    A trim's ``end_s`` None means the episode's end; a trim of the whole episode clears the trim.
    """
    root = Path(root)
    where = f"{root}: episode {episode}"
    if episode not in episodes:
        raise CurationError(f"{where}: no such episode (the session has {_ranges(sorted(episodes))})")
    if action not in ACTIONS:
        raise CurationError(f"{where}: unknown action {action!r}")
    if action == "reject" and not (reason and reason.strip()):
        raise CurationError(f"{where}: a rejection needs --reason (it is listed in the dataset card)")
    duration = episodes[episode]
    if duration is None:
        raise CurationError(f"{where}: still being recorded; decide on it when it is finished")
    span: tuple[float | None, float | None] = (None, None)
    if action == "trim":
        start = 0.0 if start_s is None else float(start_s)
        end = duration if end_s is None else float(end_s)
        if not (math.isfinite(start) and math.isfinite(end)):
            raise CurationError(f"{where}: --start and --end must be finite numbers of seconds")
        if not 0 <= start < end <= duration + 1e-6:
            raise CurationError(
                f"{where}: --start {start:g} --end {end:g} is not a span inside the episode (0 to {duration:.2f} s)"
            )
        if end - start < MIN_KEPT_S:
            raise CurationError(f"{where}: the kept span would be {end - start:.2f} s; keep at least {MIN_KEPT_S} s")
        whole = start <= 0 and end >= duration - 1e-6
        span = (None, None) if whole else (round(start, 4), round(min(end, duration), 4))
    at = time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(now()))
    decision = Decision(episode, action, at, reason.strip() if reason else None, *span)
    with curation_lock(root):
        curation = Curation.load(root)
        if action == "accept" and not curation.state(episode).rejected:
            raise CurationError(f"{where} is not rejected; nothing to accept")
        curation.decisions.append(decision)
        curation.save()
    return decision, curation.state(episode)


def _ranges(indices: list[int]) -> str:
    if not indices:
        return "no episodes"
    parts, start = [], indices[0]
    for a, b in zip(indices, [*indices[1:], None], strict=True):
        if b != a + 1:
            parts.append(f"{start}" if start == a else f"{start}-{a}")
            start = b if b is not None else start
    return "episodes " + ",".join(parts)


def trimmed(episode: RawEpisode, trim: tuple[float, float] | None) -> tuple[RawEpisode, int]:
    """The episode with only the frames inside the kept span (times unchanged), and the index of its first frame.

    Everything else (the arm reports, the metadata) is kept: states at the kept frames interpolate as before.
    """
    if trim is None:
        return episode, 0
    start = int(episode.meta.get("start_host_ns", 0) or 0)
    lo, hi = start + round(trim[0] * 1e9), start + round(trim[1] * 1e9)
    keep = [i for i, f in enumerate(episode.frames) if lo <= f.host_ns <= hi]
    first = keep[0] if keep else 0
    return replace(episode, frames=[episode.frames[i] for i in keep]), first


def with_history(episode: RawEpisode, trim: tuple[float, float] | None, history_s: float) -> tuple[RawEpisode, int]:
    """The kept span of ``trimmed``, preceded by the recording's last ``history_s`` of frames before it; returns
    the episode and how many of its first frames are that history (0 when untrimmed or trimmed from the start).

    Those frames are what a policy in control at the trim's start had just seen: build-dataset turns them into
    history-only rows (the state and frame history of the first kept samples, never samples themselves).
    """
    kept, first = trimmed(episode, trim)
    if trim is None or history_s <= 0 or not kept.frames:
        return kept, 0
    earliest = kept.frames[0].host_ns - round(history_s * 1e9)
    before = [f for f in episode.frames[:first] if f.host_ns >= earliest]
    return replace(kept, frames=before + kept.frames), len(before)


def content_hash(episode: RawEpisode) -> str:
    """A hash of the recorded streams: every frame's JPEG bytes and every arm and haptic sample's values.

    Two files with the same hash hold the same recording (a copy, or a deterministic simulation run twice); times
    on the wall clock and the file's layout do not enter it.
    """
    h = hashlib.blake2b(digest_size=16)
    for frame in episode.frames:
        h.update(len(frame.jpeg).to_bytes(8, "little"))
        h.update(frame.jpeg)
    for topic in sorted(episode.topics):
        if topic.startswith(("/manipulator/", "/haptic/", "/command/")):
            h.update(topic.encode())
            for msg in episode.topics[topic]:
                h.update(json.dumps(msg, sort_keys=True, separators=(",", ":")).encode())
    return h.hexdigest()
