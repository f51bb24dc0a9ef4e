"""A recording session: a folder of raw episode files and a manifest written atomically.

    RAW/
      session.json            manifest: one entry per episode, rewritten atomically (temp file, fsync, rename)
      .magvla.lock            the owner's advisory lock (lock.py): pid and command of the recorder
      episode_000000.mcap     one append-only MCAP file per episode (see writer.py)
      episode_000001.mcap
      ...
      quarantine/             original bytes of every file ``recover`` rebuilt or could not read (never deleted)

Episode status: ``recording`` (in flight, or the recorder died), ``complete``, ``timeout`` (``--max-duration``
ended it before success), ``aborted`` (a fault ended it; ``reason`` says which) or ``recovered`` (the recorder died;
the file was rebuilt from what had reached the disk).

A command that changes the session opens it with an ``owner`` and holds its lock until ``close``; opening then
recovers every episode left ``recording`` by a process that is gone. A command that only reads opens it without an
owner: it recovers orphans too when nobody holds the lock, and otherwise reads a snapshot (``live_owner`` names
the recorder, whose in-flight episode stays ``recording`` and untouched).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from magvla_data import __version__
from magvla_data.atomic import fsync_dir, temp_name, write_atomic
from magvla_data.contract import task_error
from magvla_data.errors import BadInput
from magvla_data.paths import OutsideFolderError, inside, plain_name
from magvla_data.record.lock import SessionBusyError, SessionLock, holder
from magvla_data.record.reader import RawEpisodeError, iter_records, read_episode
from magvla_data.record.writer import (
    CHUNK_SIZE,
    PROFILE,
    DiskFullError,
    decode_metadata,
    encode_metadata,
    log_offset_ns,
)

MANIFEST = "session.json"
REBUILD_HINT = "magvla recover rebuilds it from the episode files"
EPISODE_FILE = re.compile(r"episode_(\d{6,})\.mcap")
MANIFEST_VERSION = 1
QUARANTINE = "quarantine"
STATUSES = ("recording", "complete", "timeout", "aborted", "recovered")
FINISHED = ("complete", "timeout", "recovered")  # statuses whose file must be whole

__all__ = ["FINISHED", "QUARANTINE", "STATUSES", "EpisodeEntry", "Session", "SessionBusyError", "SessionError"]


class SessionError(BadInput):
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
    quarantined: str | None = None  # RAW-relative path of original bytes that recover kept aside
    operator: str | None = None  # who drove it (the scripted operator and its style in the simulator)


@dataclass
class Session:
    """A session folder; create or open it with ``Session.open``."""

    root: Path
    backend: str
    created_wall: str
    software_version: str = __version__
    episodes: list[EpisodeEntry] = field(default_factory=list)

    live_owner: str | None = None  # who records into it right now (read-only opens of a live session)
    recovered: list[EpisodeEntry] = field(default_factory=list)  # what opening recovered
    _lock: SessionLock | None = field(default=None, repr=False, compare=False)

    # -- opening ---------------------------------------------------------------------------------------------
    @classmethod
    def open(cls, root: Path, backend: str = "sim", create: bool = True, owner: str | None = None) -> Session:
        """Open the session at ``root`` (recovering orphaned episodes), or create it if allowed.

        ``owner`` (e.g. "magvla record") takes the session's lock until ``close``: another process that wants to
        change the session is refused with SessionBusyError until then. Without an owner the session is opened
        for reading: a live session (someone holds the lock) is read as a snapshot and nothing is changed.
        """
        root = Path(root)
        manifest = root / MANIFEST
        if manifest.is_file():
            lock = SessionLock.acquire(root, owner) if owner else _try_lock(root)
            try:
                session = cls._load(root)
                if lock is None:
                    session.live_owner = holder(root) or "another magvla process"
                elif isinstance(lock, SessionLock):
                    session._lock = lock
                    session.recovered = session.recover()
                    if owner is None:
                        session.close()
                # lock is False: read-only media; read as it is (nothing can be recovered there)
            except BaseException:
                if isinstance(lock, SessionLock):
                    lock.release()
                raise
            return session
        if root.exists() and not root.is_dir():
            raise SessionError(f"{root}: is a file, not a session folder")
        if root.is_dir() and episode_files(root):
            raise SessionError(f"{root}: holds episode files but no {MANIFEST}; magvla recover {root} rebuilds it")
        if root.exists() and any(root.iterdir()):
            raise SessionError(f"{root}: folder exists, is not empty and has no {MANIFEST}")
        if not create:
            raise SessionError(f"{root}: no recording session here (no {MANIFEST})")
        root.mkdir(parents=True, exist_ok=True)
        lock = SessionLock.acquire(root, owner or "magvla")
        session = cls(root=root, backend=backend, created_wall=time.strftime("%Y-%m-%dT%H:%M:%S%z"), _lock=lock)
        session.save()
        if owner is None:
            session.close()
        return session

    def close(self) -> None:
        """Release the session's lock (if this process holds it)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def require_owner(self) -> None:
        """Raise SessionBusyError unless this process may change the session."""
        if self.live_owner is not None:
            raise SessionBusyError(f"{self.root}: in use by {self.live_owner}; wait for it to finish")

    @classmethod
    def _load(cls, root: Path) -> Session:
        path = root / MANIFEST
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise SessionError(f"{path}: not a valid session manifest ({exc}); {REBUILD_HINT}") from None
        if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
            raise SessionError(f'{path}: not a valid session manifest (needs an "episodes" list); {REBUILD_HINT}')
        for key in ("backend", "created_wall"):
            if not isinstance(data.get(key), str):
                raise SessionError(f"{path}: field {key!r} must be a string, got {data.get(key)!r}")
        version = data.get("software_version", "?")
        episodes = [_entry(path, k, e) for k, e in enumerate(data["episodes"])]
        for name in ("index", "file"):
            seen: set[object] = set()
            for e in episodes:
                value = getattr(e, name)
                if value in seen:
                    raise SessionError(f"{path}: two episodes have {name} {value!r}")
                seen.add(value)
        return cls(
            root=root,
            backend=data["backend"],
            created_wall=data["created_wall"],
            software_version=version if isinstance(version, str) else "?",
            episodes=episodes,
        )

    @classmethod
    def rebuild(cls, root: Path) -> tuple[Session, list[str]]:
        """Write ``root``'s manifest anew from its episode files (each describes itself: its ``magvla.episode``
        metadata and end record), as rosbag2's reindex or ``mcap recover`` do; returns the session and notes.

        A damaged manifest is kept in quarantine/ first; an episode file that cannot be read is moved there (and
        named in the notes); an unfinished one is listed ``recording`` and recovered as at any open. Curation
        decisions and label files are kept: they refer to episodes by index, which the file names carry.
        """
        root = Path(root)
        lock = SessionLock.acquire(root, "magvla recover")
        notes: list[str] = []
        try:
            session = cls(root=root, backend="sim", created_wall=time.strftime("%Y-%m-%dT%H:%M:%S%z"), _lock=lock)
            if (root / MANIFEST).exists():
                notes.append(f"the damaged manifest is kept in {session._quarantine(root / MANIFEST, move=True)}")
            backends, walls = set(), []
            for index, path in episode_files(root):
                try:
                    inside(root, path.name, str(path))
                except OutsideFolderError as exc:  # never read, moved or listed
                    notes.append(f"{path.name}: left out ({exc})")
                    continue
                try:
                    episode = read_episode(path, with_frames=False)
                except RawEpisodeError as exc:
                    cause = str(exc).removeprefix(f"{path}: ")
                    notes.append(f"{path.name}: unreadable ({cause}); moved to {session._quarantine(path, move=True)}")
                    continue
                entry, backend, wall = _entry_of(index, path.name, episode)
                session.episodes.append(entry)
                backends.add(backend)
                if wall is not None:
                    walls.append(wall)
            session.backend = backends.pop() if len(backends) == 1 else "hardware" if backends else "sim"
            if walls:
                session.created_wall = time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(min(walls) / 1e9))
            session.save()
            session.recovered = session.recover()
        except BaseException:
            lock.release()
            raise
        return session, notes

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
        try:
            write_atomic(self.root / MANIFEST, json.dumps(data, indent=1))
        except OSError as exc:
            if exc.errno == errno.ENOSPC:
                raise DiskFullError(errno.ENOSPC, "disk full", str(self.root / MANIFEST)) from exc
            raise

    def next_index(self) -> int:
        return max((e.index for e in self.episodes), default=-1) + 1

    def begin(self, task: str, seed: int | None, start_host_ns: int, operator: str | None = None) -> EpisodeEntry:
        """Register a new in-flight episode (before its file exists)."""
        index = self.next_index()
        entry = EpisodeEntry(
            index=index,
            file=f"episode_{index:06d}.mcap",
            task=task,
            seed=seed,
            start_host_ns=start_host_ns,
            operator=operator,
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
        """The episode's file, inside the session folder (a link that leads outside is refused)."""
        return inside(self.root, entry.file, f"{self.root / MANIFEST}: episode {entry.index}: file")

    # -- recovery --------------------------------------------------------------------------------------------
    def recover(self) -> list[EpisodeEntry]:
        """Rebuild every episode left ``recording`` from what reached the disk; returns the recovered entries.

        Nothing is deleted: the original bytes of a file that is rebuilt, or that cannot be read at all, are kept
        in ``quarantine/`` (the entry's ``quarantined`` names the copy) and the entry's ``reason`` says why.
        """
        self.require_owner()
        done = []
        for entry in self.episodes:
            if entry.status != "recording":
                continue
            path = self.path_of(entry)
            if not path.exists():
                self.finish(
                    entry, "aborted", "interrupted before anything was recorded (no file was created)", frames=0
                )
                done.append(entry)
                continue
            try:
                episode = read_episode(path, with_frames=False)
            except RawEpisodeError as exc:
                kept = self._quarantine(path, move=True)
                self.finish(
                    entry,
                    "aborted",
                    f"unreadable after the recorder stopped ({str(exc).removeprefix(f'{path}: ')}); "
                    f"its bytes are kept in {kept}",
                    frames=0,
                    quarantined=kept,
                )
                done.append(entry)
                continue
            if not episode.complete:
                tmp = temp_name(path, "recovering")
                try:
                    _rebuild(path, tmp)
                    entry.quarantined = self._quarantine(path, move=False)
                    os.replace(tmp, path)
                    fsync_dir(self.root)
                except BaseException as exc:
                    with contextlib.suppress(OSError):
                        tmp.unlink()
                    if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
                        raise DiskFullError(
                            errno.ENOSPC, "disk full; free some space and run recover again", str(path)
                        ) from exc
                    raise
                episode = read_episode(path, with_frames=False)
            end = episode.end or {}
            start = int(episode.meta.get("start_host_ns", entry.start_host_ns))
            last_ns = max(episode.last_log_ns, start)  # a file killed before its first message reached the disk
            why = entry.reason or "recorder interrupted (crash or kill)"
            self.finish(
                entry,
                "recovered",
                f"{why}; kept everything that reached the disk",
                frames=len(episode.frames),
                end_host_ns=end.get("end_host_ns", last_ns),
                duration_s=(last_ns - start) / 1e9,
            )
            done.append(entry)
        return done

    def _quarantine(self, path: Path, move: bool) -> str:
        """Keep ``path``'s bytes under quarantine/ (moved, or hard-linked so the rebuild can replace the name)."""
        folder = self.root / QUARANTINE
        folder.mkdir(exist_ok=True)
        target = folder / path.name
        n = 1
        while target.exists() and not (not move and not path.is_symlink() and os.path.samefile(target, path)):
            target, n = folder / f"{path.stem}.{n}{path.suffix}", n + 1
        if path.is_symlink():  # the bytes themselves, never a link (path_of checked that it stays inside)
            if not target.exists():
                shutil.copy2(path, target)
            if move:
                path.unlink()
        elif move:
            os.replace(path, target)
        elif not target.exists():
            try:
                os.link(path, target)
            except OSError:
                shutil.copy2(path, target)
        fsync_dir(folder)
        return str(target.relative_to(self.root))


def _try_lock(root: Path) -> SessionLock | None | bool:
    """The session's lock if nobody holds it (taken quietly), None if someone does, False on read-only media."""
    try:
        return SessionLock.acquire(root, None)
    except SessionBusyError:
        return None
    except PermissionError:
        return False
    except OSError as exc:
        if exc.errno == errno.EROFS:
            return False
        raise


def _rebuild(path: Path, tmp: Path) -> None:
    """Write an unfinished MCAP file's records again, as a finished file with an index, to ``tmp``."""
    last_ns = 0
    frames = 0
    version, offset_ns, start_ns = 1, 0, 0
    with open(tmp, "wb") as out:
        writer = Writer(out, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD, enable_data_crcs=True)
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
                if record.name == "magvla.episode":
                    with contextlib.suppress(ValueError, TypeError):
                        meta = decode_metadata(record.metadata)
                        version, offset_ns = int(meta.get("format_version") or 1), log_offset_ns(meta)
                        start_ns = int(meta.get("start_host_ns") or 0)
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
            "end_host_ns": last_ns - offset_ns if last_ns else start_ns,  # no message: it ended where it began
            "frames": frames,
            "dropped_frames": None,
            "camera_stalls": None,
            "stalls": None,
            "summary": None,
        }
        writer.add_metadata("magvla.episode_end", encode_metadata(end, version))
        writer.finish()
        out.flush()
        os.fsync(out.fileno())


_OPTIONAL = {"seed": int, "reason": str, "end_host_ns": int, "summary": dict, "quarantined": str, "operator": str}
_COUNTS = ("frames", "start_host_ns")


def _entry(path: Path, k: int, raw: object) -> EpisodeEntry:
    """Manifest entry ``k``, every field checked (type, range); SessionError names the entry and the field."""
    if not isinstance(raw, dict):
        raise SessionError(f"{path}: episode entry {k} is not an object")
    index = raw.get("index")
    if not isinstance(index, int) or isinstance(index, bool) or index < 0:
        raise SessionError(f"{path}: episode entry {k}: field 'index' must be an integer >= 0, got {index!r}")
    where = f"{path}: episode {index}"
    known = {f.name for f in fields(EpisodeEntry)}
    unknown = sorted(set(raw) - known)
    missing = sorted({"file", "task", "seed"} - set(raw))
    if unknown or missing:
        what = f"unknown field {unknown[0]!r}" if unknown else f"missing field {missing[0]!r}"
        raise SessionError(f"{where}: {what}")
    file = plain_name(raw["file"], f"{where}: file")
    if not file.endswith(".mcap"):
        raise SessionError(f"{where}: field 'file' must name an .mcap file, got {file!r}")
    if (why := task_error(raw["task"])) is not None:
        raise SessionError(f"{where}: field 'task' {why}")
    if raw.get("status", "recording") not in STATUSES:
        raise SessionError(f"{where}: field 'status' must be one of {', '.join(STATUSES)}, got {raw['status']!r}")
    for name, kind in _OPTIONAL.items():
        value = raw.get(name)
        if value is not None and (not isinstance(value, kind) or isinstance(value, bool)):
            raise SessionError(f"{where}: field {name!r} must be {kind.__name__} or null, got {value!r}")
    for name in _COUNTS:
        value = raw.get(name, 0)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise SessionError(f"{where}: field {name!r} must be an integer >= 0, got {value!r}")
    duration = raw.get("duration_s", 0.0)
    if not isinstance(duration, int | float) or isinstance(duration, bool) or not 0 <= duration < float("inf"):
        raise SessionError(f"{where}: field 'duration_s' must be a number of seconds >= 0, got {duration!r}")
    if raw.get("quarantined") is not None:
        inside(path.parent, raw["quarantined"], f"{where}: quarantined")
    return EpisodeEntry(**raw)


def episode_files(root: Path) -> list[tuple[int, Path]]:
    """The session folder's episode files (``episode_NNNNNN.mcap``) by index."""
    found = [(int(m.group(1)), p) for p in Path(root).iterdir() if (m := EPISODE_FILE.fullmatch(p.name))]
    return sorted(found)


def _entry_of(index: int, name: str, episode: Any) -> tuple[EpisodeEntry, str, int | None]:
    """The manifest entry an episode file describes, its backend, and its start on the wall clock (ns)."""
    meta, end = episode.meta, episode.end or {}
    start = int(meta.get("start_host_ns") or 0)
    seed = meta.get("seed") if isinstance(meta.get("seed"), int) else None
    operator = meta.get("operator") if isinstance(meta.get("operator"), str) else None
    entry = EpisodeEntry(index=index, file=name, task=str(meta["task"]), seed=seed, start_host_ns=start)
    entry.operator = operator
    if episode.complete and end.get("status") in STATUSES:
        entry.status = str(end["status"])
        entry.reason = end.get("reason") if isinstance(end.get("reason"), str) else None
        entry.frames = len(episode.frames)
        end_ns = end.get("end_host_ns")
        entry.end_host_ns = end_ns if isinstance(end_ns, int) else episode.last_log_ns
        entry.duration_s = max(0.0, (entry.end_host_ns - start) / 1e9)
        entry.summary = end.get("summary") if isinstance(end.get("summary"), dict) else None
    # else: unfinished (the recorder died): "recording", and recover() rebuilds it
    offset = (meta.get("clock_offsets") or {}).get("wall_minus_master_ns")
    wall = start + offset if isinstance(offset, int) else None
    return entry, str(meta.get("backend") or "sim"), wall
