"""A recording session: a folder of raw episode files and a manifest written atomically.

    RAW/
      session.json            manifest: one entry per episode, rewritten atomically (temp file, fsync, rename)
      episode_000000.mcap     one append-only MCAP file per episode (see writer.py)
      episode_000001.mcap
      ...

Episode status: ``recording`` (in flight, or the recorder died), ``complete``, ``aborted`` (a fault ended it;
``reason`` says which) or ``recovered`` (the recorder died; the file was rebuilt from what had reached the disk).
Opening a session recovers every episode left in ``recording`` first, so no command ever sees a half-written file.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from magvla_data import __version__
from magvla_data.record.reader import RawEpisodeError, iter_records, read_episode
from magvla_data.record.writer import CHUNK_SIZE, PROFILE

MANIFEST = "session.json"
MANIFEST_VERSION = 1
STATUSES = ("recording", "complete", "aborted", "recovered")


class SessionError(ValueError):
    """A session folder that cannot be used; the message names the path and the cause."""


@dataclass
class EpisodeEntry:
    """One episode in the manifest."""

    index: int
    file: str
    task: str
    seed: int | None
    status: str = "recording"
    reason: str | None = None
    frames: int = 0
    duration_s: float = 0.0
    start_host_ns: int = 0
    end_host_ns: int | None = None
    summary: dict[str, Any] | None = None


@dataclass
class Session:
    """A session folder; create or open it with ``Session.open``."""

    root: Path
    backend: str
    created_wall: str
    software_version: str = __version__
    episodes: list[EpisodeEntry] = field(default_factory=list)

    # -- opening ---------------------------------------------------------------------------------------------
    @classmethod
    def open(cls, root: Path, backend: str = "sim", create: bool = True) -> Session:
        """Open (and recover) the session at ``root``, or create it if allowed."""
        root = Path(root)
        manifest = root / MANIFEST
        if manifest.is_file():
            session = cls._load(root)
            session.recover()
            return session
        if root.exists() and any(root.iterdir()):
            raise SessionError(f"{root}: folder exists, is not empty and has no {MANIFEST}")
        if not create:
            raise SessionError(f"{root}: no recording session here (no {MANIFEST})")
        root.mkdir(parents=True, exist_ok=True)
        session = cls(root=root, backend=backend, created_wall=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        session.save()
        return session

    @classmethod
    def _load(cls, root: Path) -> Session:
        path = root / MANIFEST
        try:
            data = json.loads(path.read_text())
            episodes = [EpisodeEntry(**e) for e in data["episodes"]]
            return cls(
                root=root,
                backend=data["backend"],
                created_wall=data["created_wall"],
                software_version=data.get("software_version", "?"),
                episodes=episodes,
            )
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise SessionError(f"{path}: not a valid session manifest ({exc})") from None

    # -- manifest --------------------------------------------------------------------------------------------
    def save(self) -> None:
        """Rewrite the manifest atomically: a reader sees the old one or the new one, never a mix."""
        data = {
            "format_version": MANIFEST_VERSION,
            "backend": self.backend,
            "created_wall": self.created_wall,
            "software_version": self.software_version,
            "episodes": [asdict(e) for e in self.episodes],
        }
        tmp = self.root / f".{MANIFEST}.tmp"
        with open(tmp, "w") as f:
            json.dump(data, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.root / MANIFEST)
        dir_fd = os.open(self.root, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)

    def next_index(self) -> int:
        return max((e.index for e in self.episodes), default=-1) + 1

    def begin(self, task: str, seed: int | None, start_host_ns: int) -> EpisodeEntry:
        """Register a new in-flight episode (before its file exists)."""
        index = self.next_index()
        entry = EpisodeEntry(
            index=index, file=f"episode_{index:06d}.mcap", task=task, seed=seed, start_host_ns=start_host_ns
        )
        self.episodes.append(entry)
        self.save()
        return entry

    def finish(self, entry: EpisodeEntry, status: str, reason: str | None, **fields: Any) -> None:
        if status not in STATUSES:
            raise ValueError(f"unknown episode status {status!r}")
        entry.status, entry.reason = status, reason
        for k, v in fields.items():
            setattr(entry, k, v)
        self.save()

    def path_of(self, entry: EpisodeEntry) -> Path:
        return self.root / entry.file

    # -- recovery --------------------------------------------------------------------------------------------
    def recover(self) -> list[EpisodeEntry]:
        """Rebuild every episode left ``recording`` from what reached the disk; returns the recovered entries."""
        done = []
        for entry in self.episodes:
            if entry.status != "recording":
                continue
            path = self.path_of(entry)
            try:
                episode = read_episode(path, with_frames=False)
            except RawEpisodeError:
                path.unlink(missing_ok=True)
                self.finish(entry, "aborted", "interrupted before anything was recorded", frames=0)
                done.append(entry)
                continue
            if not episode.complete:
                _rebuild(path, entry)
                episode = read_episode(path, with_frames=False)
            end = episode.end or {}
            start = int(episode.meta.get("start_host_ns", entry.start_host_ns))
            self.finish(
                entry,
                "recovered",
                "recorder interrupted (crash or kill); kept everything that reached the disk",
                frames=len(episode.frames),
                end_host_ns=end.get("end_host_ns", episode.last_log_ns),
                duration_s=(episode.last_log_ns - start) / 1e9,
            )
            done.append(entry)
        return done


def _rebuild(path: Path, entry: EpisodeEntry) -> None:
    """Rewrite an unfinished MCAP file as a finished one with an index (atomically)."""
    tmp = path.with_name(f".{path.name}.recovering")
    last_ns = 0
    frames = 0
    with open(tmp, "wb") as out:
        writer = Writer(out, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library=f"magvla {__version__} (recovered)")
        schema_map: dict[int, int] = {}
        channel_map: dict[int, int] = {}
        image_channel = -1
        for record in iter_records(path):
            if isinstance(record, Schema):
                schema_map[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel):
                channel_map[record.id] = writer.register_channel(
                    record.topic, record.message_encoding, schema_map.get(record.schema_id, 0), record.metadata
                )
                if record.topic == "/microscope/image":
                    image_channel = record.id
            elif isinstance(record, Metadata) and record.name != "magvla.episode_end":
                writer.add_metadata(record.name, record.metadata)
            elif isinstance(record, Message) and record.channel_id in channel_map:
                writer.add_message(
                    channel_map[record.channel_id], record.log_time, record.data, record.publish_time, record.sequence
                )
                last_ns = max(last_ns, record.log_time)
                frames += record.channel_id == image_channel
            elif isinstance(record, Footer):
                break
        end = {
            "status": "recovered",
            "reason": "recorder interrupted (crash or kill)",
            "end_host_ns": last_ns,
            "frames": frames,
            "dropped_frames": None,
            "camera_stalls": None,
            "summary": None,
        }
        writer.add_metadata("magvla.episode_end", {k: json.dumps(v) for k, v in end.items()})
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, path)
