"""One owner per session: an OS advisory lock on ``RAW/.magvla.lock``.

The recorder (and every command that changes a session: ``recover``, ``label-phases``, the curation commands)
holds an exclusive ``flock`` on the lock file for as long as it runs and writes its pid and command into it. The
lock belongs to the open file, so it dies with the process: a kill -9 never leaves a stale lock. A second
command that wants to change the session is refused with one line naming the holder; commands that only read
take a snapshot instead (finished episodes are immutable; the one in flight is left alone).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path

from magvla_data.atomic import lock_holder, try_flock, write_holder
from magvla_data.errors import BadInput

LOCK_FILE = ".magvla.lock"


class SessionBusyError(BadInput):
    """Another process owns the session; the message names the session and the owner's pid."""


class SessionLock:
    """An exclusive lock on one session folder (``SessionLock.acquire``); release it with ``release``."""

    def __init__(self, root: Path, fd: int) -> None:
        self.root = root
        self._fd: int | None = fd

    @classmethod
    def acquire(cls, root: Path, owner: str | None) -> SessionLock:
        """Lock ``root`` or raise SessionBusyError; ``owner`` (e.g. "magvla record") is written for others to see.

        ``owner=None`` takes the lock quietly (a reader recovering orphaned episodes) and leaves the file as it is.
        """
        root = Path(root)
        fd, who = try_flock(root / LOCK_FILE)
        if fd is None:
            raise SessionBusyError(
                f"{root}: in use by {who}; wait for it to finish (a killed process releases it at once)"
            )
        if owner is not None:
            with contextlib.suppress(OSError):
                write_holder(fd, owner)
        return cls(root, fd)

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            with contextlib.suppress(OSError):
                fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def __del__(self) -> None:
        self.release()


def holder(root: Path) -> str | None:
    """Who holds the lock on ``root`` right now ("magvla record (pid 123)"), or None if nobody does."""
    path = Path(root) / LOCK_FILE
    if not path.is_file():
        return None
    fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return lock_holder(fd)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)
