"""The sessions under review, framework-free: what the page's requests read and the decisions they make.

    rows()        manifest rows (``episodes.manifest_rows``) + the integrity checks done so far + flags, the
                  flagged first; a background thread checks each finished episode once (cached by file, size
                  and mtime, so an episode rewritten by ``magvla recover`` is checked again), in this process
    timeline()    what the page draws for one episode (``timeline.timeline``)
    frame()       one stored JPEG, as recorded
    decide()      reject / accept / trim (``curation.decide``) and the phase switch (``override.move_switch``):
                  the code and the lock ``magvla episodes`` uses, so the CLI and the page always agree
    version()     changes whenever a manifest, curation file, labels sidecar or override changes (the page polls
                  it and refreshes: a decision made in the CLI shows without a reload)

Sessions and episodes are named by their position in the list given and their index, never by a path from the
request. The episode a recorder is writing is read as far as it is written, and is read-only.
"""

from __future__ import annotations

import hashlib
import logging
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

from magvla_data.episodes import apply_check, check_args, check_episode, finish_rows, flags, manifest_rows, needs_check
from magvla_data.errors import BadInput
from magvla_data.labels.override import move_switch
from magvla_data.record.curation import CURATION, CurationError, decide
from magvla_data.record.lock import holder
from magvla_data.record.reader import RawEpisode, RawEpisodeError, read_episode, read_first_frame
from magvla_data.record.session import MANIFEST, Session
from magvla_data.review.timeline import timeline

# what the page draws besides the frames (the haptic and command streams, most of a file's messages, are not read:
# the background check reads every stream and flags what is wrong)
TOPICS = {"/manipulator/left", "/manipulator/right", "/sim/ground_truth", "/events"}
CACHED_EPISODES = 4  # episodes kept in memory with their frames (the one on screen and a few visited)
SIDE_SUFFIXES = (".labels.json", ".labels.override.json")
log = logging.getLogger("magvla.review")


class ReviewError(BadInput):
    """A request the page made that cannot be done (no such episode, a bad decision); the message says why."""


def _stat_key(path: Path) -> tuple[str, int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return str(path), st.st_size, st.st_mtime_ns


class ReviewState:
    """The sessions at ``roots`` under review (module docstring); ``check_in_background`` starts the checker."""

    def __init__(self, roots: list[Path], check_in_background: bool = True) -> None:
        self.roots = [Path(r) for r in roots]
        for root in self.roots:
            Session.open(root, create=False)  # SessionError (one line) for a folder that is not a session
        self._lock = threading.Lock()
        self._checks: dict[tuple[str, int, int], dict[str, Any]] = {}
        self._episodes: OrderedDict[tuple[str, int, int], RawEpisode] = OrderedDict()
        self._files: dict[tuple[int, int], Path] = {}  # (session, index) -> file, as the last rows named it
        self._manifest: tuple[str, list[dict[str, Any]]] | None = None  # (its key, manifest_rows) last read
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._checker: threading.Thread | None = None
        self.check_error: str | None = None
        if check_in_background:
            self._checker = threading.Thread(target=self._check_loop, name="magvla-review-checks", daemon=True)
            self._checker.start()

    def close(self) -> None:
        """Stop the background check (the episode being checked is finished first)."""
        self._stop.set()
        self._wake.set()
        if self._checker is not None:
            self._checker.join(timeout=5)

    # -- rows --------------------------------------------------------------------------------------------------
    def _rows(self) -> tuple[str, list[tuple[dict[str, Any], tuple[str, int, int] | None]]]:
        """(the ``version()`` the rows were read at, every row with what the checks found so far and its flags,
        with the key its check is cached under: None for an episode not finished or missing); duplicates are
        found across all the sessions, so one row needs them all."""
        version, rows = self._manifest_rows()
        sessions = {str(r): i for i, r in enumerate(self.roots)}
        keys = []
        for row in rows:
            row["session_id"] = sessions[row["session"]]
            key = _stat_key(Path(row["file"])) if needs_check(row) else None
            if needs_check(row) and key is None:
                row["problems"] = [f"missing (the manifest lists it as {row['status']}, {row['frames']} frames)"]
            with self._lock:
                self._files[(row["session_id"], row["index"])] = Path(row["file"])
                result = self._checks.get(key) if key is not None else None
            if result is not None:
                apply_check(row, result)
            keys.append(key)
        finish_rows(rows)
        for row in rows:
            row["flags"] = flags(row)
        return version, list(zip(rows, keys, strict=True))

    def _manifest_rows(self) -> tuple[str, list[dict[str, Any]]]:
        """(``version()``, ``manifest_rows`` of the sessions), read again only when the version or a session's lock
        holder changed (a recorder that ended or died: reading the session then recovers its orphaned episode);
        each row a copy (the callers set its keys)."""
        version = self.version()
        key = version + repr([holder(root) for root in self.roots])
        with self._lock:
            cached = self._manifest
        if cached is None or cached[0] != key:
            cached = (key, manifest_rows(self.roots))
            with self._lock:
                self._manifest = cached
        return version, [dict(row) for row in cached[1]]

    def rows(self) -> dict[str, Any]:
        """Every episode's row with its flags, the flagged first (then session and index order)."""
        version, pairs = self._rows()
        rows = [row for row, _ in pairs]
        rows.sort(key=lambda r: (not r["flags"], r["session_id"], r["index"]))
        to_check = sum(1 for r in rows if needs_check(r) and (r["checked"] or not r["problems"]))
        return {
            "sessions": [str(r) for r in self.roots],
            "episodes": rows,
            "checked": sum(1 for r in rows if r["checked"]),
            "check_error": self.check_error,
            "to_check": to_check,
            "version": version,  # the one the rows were read at: a change after them shows as a newer one
        }

    def check_all(self) -> int:
        """Check every finished episode not checked yet (what the background thread does); how many it checked."""
        done = 0
        for row, key in self._rows()[1]:
            if self._stop.is_set():
                break
            if key is None:
                continue
            with self._lock:
                known = key in self._checks
            if not known:
                result = check_episode(*check_args(row))
                with self._lock:
                    self._checks[key] = result
                done += 1
        return done

    def _check_loop(self) -> None:
        seen = None
        while not self._stop.is_set():
            version = self.version()
            if version != seen:
                try:
                    self.check_all()
                except (BadInput, OSError):  # a session that cannot be read now: rows() names it
                    pass
                except Exception as exc:  # a bug: the page says the check stopped, the terminal has the traceback
                    log.exception("magvla review: the integrity check stopped")
                    self.check_error = f"the integrity check stopped (a bug: {type(exc).__name__}: {exc})"
                    return
                seen = version
            self._wake.wait(1.0)
            self._wake.clear()

    def checked(self) -> int:
        """How many episode files the background thread has checked."""
        with self._lock:
            return len(self._checks)

    def version(self) -> str:
        """A digest of the sizes and times of every file whose change the page should show."""
        h = hashlib.blake2b(digest_size=8)
        for root in self.roots:
            try:
                names = sorted(p.name for p in root.iterdir())
            except OSError:
                names = []
            for name in names:
                if name in (MANIFEST, CURATION) or name.endswith(SIDE_SUFFIXES):
                    h.update(repr(_stat_key(root / name)).encode())
        return h.hexdigest()

    # -- one episode -------------------------------------------------------------------------------------------
    def row(self, session_id: int, index: int) -> dict[str, Any]:
        if not 0 <= session_id < len(self.roots):
            raise ReviewError(f"no session {session_id} (the page shows {len(self.roots)})")
        root = str(self.roots[session_id])
        row = next((r for r, _ in self._rows()[1] if r["session_id"] == session_id and r["index"] == index), None)
        if row is None:
            raise ReviewError(f"{root}: no episode {index}")
        return row

    def _file(self, session_id: int, index: int) -> Path:
        """The episode's file, as the last rows read named it (the rows read again when it is not known)."""
        with self._lock:
            path = self._files.get((session_id, index))
        return path if path is not None else Path(self.row(session_id, index)["file"])

    def _cached(self, path: Path) -> tuple[tuple[str, int, int], RawEpisode | None]:
        key = _stat_key(path)
        if key is None:
            raise ReviewError(f"{path}: missing (the session's manifest lists it)")
        with self._lock:
            episode = self._episodes.get(key)
            if episode is not None:
                self._episodes.move_to_end(key)
        return key, episode

    def _read(self, path: Path) -> RawEpisode:
        """The episode at ``path`` (cached by its size and time: one being written is read again as it grows)."""
        key, episode = self._cached(path)
        if episode is None:
            try:
                episode = read_episode(path, topics=TOPICS)
            except RawEpisodeError as exc:
                raise ReviewError(str(exc)) from None
            with self._lock:
                self._episodes[key] = episode
                while len(self._episodes) > CACHED_EPISODES:
                    self._episodes.popitem(last=False)
        return episode

    def episode(self, session_id: int, index: int) -> tuple[dict[str, Any], RawEpisode]:
        """The episode's row and its contents (read as far as written, for the one being recorded)."""
        row = self.row(session_id, index)
        return row, self._read(Path(row["file"]))

    def timeline(self, session_id: int, index: int) -> dict[str, Any]:
        row, episode = self.episode(session_id, index)
        problems = episode.problems(row["frames"] if row["recorded_status"] != "recording" else None)
        return {"row": row, "problems": problems, "read_only": row["recorded_status"] == "recording"} | timeline(
            episode, row
        )

    def frame(self, session_id: int, index: int, k: int) -> bytes:
        """Frame ``k``'s JPEG bytes as recorded (the first from the file's start alone, while the episode is not
        read yet: the page shows it before the timeline arrives)."""
        path = self._file(session_id, index)
        if k == 0 and self._cached(path)[1] is None:
            try:
                first = read_first_frame(path)
            except RawEpisodeError as exc:
                raise ReviewError(str(exc)) from None
            if first is None:
                raise ReviewError(f"{path}: holds no camera frame yet")
            return first.jpeg
        episode = self._read(path)
        if not 0 <= k < len(episode.frames):
            raise ReviewError(f"{episode.path}: no frame {k} (it holds {len(episode.frames)})")
        jpeg = episode.frames[k].jpeg
        if not jpeg:
            raise ReviewError(f"{episode.path}: frame {k} is not a whole JPEG image")
        return jpeg

    # -- decisions ---------------------------------------------------------------------------------------------
    def decide(self, session_id: int, index: int, request: dict[str, Any]) -> dict[str, Any]:
        """One decision from the page: ``{"action": "reject"|"accept"|"trim"|"switch", ...}``; the new row."""
        row = self.row(session_id, index)
        root = self.roots[session_id]
        action = request.get("action")
        if row["recorded_status"] == "recording":
            raise ReviewError(f"{root}: episode {index}: still being recorded; decide on it when it is finished")
        if action == "switch":
            at_s = request.get("at_s")
            if at_s is not None and (isinstance(at_s, bool) or not isinstance(at_s, int | float)):
                raise ReviewError(f"{root}: episode {index}: the switch time must be a number of seconds")
            move_switch(root, index, None if at_s is None else float(at_s))
        elif action in ("reject", "accept", "trim"):
            numbers = {k: request.get(k) for k in ("start_s", "end_s")}
            if any(v is not None and (isinstance(v, bool) or not isinstance(v, int | float)) for v in numbers.values()):
                raise ReviewError(f"{root}: episode {index}: a trim's start and end must be numbers of seconds")
            reason = request.get("reason")
            session = Session.open(root, create=False)
            durations = {e.index: (None if e.status == "recording" else e.duration_s) for e in session.episodes}
            decide(
                root,
                index,
                str(action),
                episodes=durations,
                reason=reason if isinstance(reason, str) else None,
                start_s=numbers["start_s"],
                end_s=numbers["end_s"],
            )
        else:
            raise ReviewError(f"unknown decision {action!r} (reject, accept, trim or switch)")
        self._wake.set()
        return self.row(session_id, index)


__all__ = ["CurationError", "ReviewError", "ReviewState"]
