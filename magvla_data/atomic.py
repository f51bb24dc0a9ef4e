"""Files and folders that appear whole or not at all, with temp names that always fit the filesystem.

Every magvla output (manifests, label sidecars, datasets, Rerun files) is written under a temporary name in the
same folder and renamed into place; a failure removes the temporary (no zero-length leftovers on a full disk), and
a kill leaves only a name that ``stale_partials`` recognises and a later run cleans up.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import re
import shutil
from collections.abc import Iterator
from pathlib import Path

NAME_MAX = 255


def temp_name(path: Path, tag: str) -> Path:
    """``.<name>.<tag>`` beside ``path``, or ``.<hash>.<tag>`` when that would pass the 255-byte name limit."""
    path = Path(path)
    name = f".{path.name}.{tag}"
    if len(os.fsencode(name)) > NAME_MAX:
        name = f".{hashlib.sha1(os.fsencode(path.name)).hexdigest()[:16]}.{tag}"
    return path.with_name(name)


def fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temp file (fsynced, renamed); on any failure the temp file is removed."""
    path = Path(path)
    tmp = temp_name(path, "tmp")
    raw = data.encode() if isinstance(data, str) else data
    try:
        with open(tmp, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def partial_path(out: Path) -> Path:
    """Where a folder output is built before it is renamed to ``out`` (the pid names the builder)."""
    return temp_name(Path(out), f"partial-{os.getpid()}")


def stale_partials(out: Path) -> Iterator[Path]:
    """Partial outputs for ``out`` left by builders that no longer run (killed or crashed)."""
    out = Path(out)
    stem = temp_name(out, "partial-0").name[: -len("0")]
    pattern = re.compile(re.escape(stem) + r"(\d+)$")
    if not out.parent.is_dir():
        return
    for entry in out.parent.iterdir():
        m = pattern.match(entry.name)
        if m and int(m.group(1)) != os.getpid() and not pid_alive(int(m.group(1))):
            yield entry


def remove_stale_partials(out: Path) -> list[Path]:
    """Delete the partial outputs for ``out`` whose builder is gone; returns what was removed."""
    removed = []
    for entry in stale_partials(out):
        if entry.is_dir():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                entry.unlink()
        removed.append(entry)
    return removed


def replace_folder(new: Path, dest: Path) -> None:
    """Put the finished folder ``new`` at ``dest``: an old ``dest`` is moved aside first and removed after, so
    ``dest`` is always the old folder or the new one, never a mix."""
    if dest.exists():
        old = temp_name(dest, f"old-{os.getpid()}")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(dest, old)
        os.replace(new, dest)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(new, dest)
    fsync_dir(dest.parent)


def try_flock(path: Path) -> tuple[int, None] | tuple[None, str]:
    """Open ``path`` (created if missing) and take its exclusive ``flock`` without waiting: ``(fd, None)``, or
    ``(None, who holds it)`` when another open file holds it. The lock dies with the process that holds the fd."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        who = lock_holder(fd)
        os.close(fd)
        return None, who
    except BaseException:
        os.close(fd)
        raise
    return fd, None


def write_holder(fd: int, owner: str) -> None:
    """Write ``PID OWNER`` into a held lock file, for ``lock_holder`` of those it refuses."""
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()} {owner}\n".encode(), 0)


def lock_holder(fd: int) -> str:
    """Who holds the lock file open at ``fd``, from the ``PID COMMAND`` line its holder wrote in it."""
    try:
        text = os.pread(fd, 200, 0).decode(errors="replace").strip()
    except OSError:
        text = ""
    pid, _, command = text.partition(" ")
    if not pid.isdigit():
        return "another magvla process"
    return f"{command or 'magvla'} (pid {pid})"


@contextlib.contextmanager
def folder_output(out: Path, replace: bool = False) -> Iterator[Path]:
    """Build a folder output in a partial folder beside ``out`` (yielded) and rename it into place when the block
    ends without an error: readers see the old folder or the new one, never a half-written one. Partials left by
    builders that are gone are removed first; on an error the partial is removed and ``out`` stays as it was.

    The caller holds ``OutputLock(out)`` (one writer); an ``out`` that exists at the end is replaced only with
    ``replace`` (the user's --overwrite), so a folder that appeared meanwhile is never renamed over."""
    out = Path(out)
    remove_stale_partials(out)
    partial = partial_path(out)
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir()
    try:
        yield partial
        if out.exists() and not replace:
            from magvla_data.errors import OutputBusyError

            raise OutputBusyError(f"{out}: appeared while this output was written; not replaced (see --overwrite)")
        replace_folder(partial, out)
    except BaseException as exc:
        shutil.rmtree(partial, ignore_errors=True)
        from magvla_data.errors import as_environment_error

        refused = as_environment_error(exc, out)  # disk full inside a library: name the output the user gave
        if refused is not None:
            raise refused from exc
        raise


class OutputLock:
    """One writer per output: an exclusive ``flock`` on ``.<name>.lock`` beside the output ``out`` (a folder or a
    file, which need not exist yet), held while the output is written, with the holder's pid and command in it.

    A second writer is refused with OutputBusyError naming the holder; the lock dies with its process (a kill -9
    leaves nothing stale). The lock file is removed on release; an acquirer that finds its file was removed by a
    releasing holder in the meantime tries again, so two writers never hold two different files.
    """

    def __init__(self, out: Path, owner: str) -> None:
        self.out = Path(out)
        self.path = temp_name(self.out, "lock")
        self.owner = owner
        self._fd: int | None = None

    def __enter__(self) -> OutputLock:

        from magvla_data.errors import OutputBusyError

        for _ in range(100):
            try:
                fd, who = try_flock(self.path)
            except OSError as exc:  # read-only media, no permission, disk full: name the user's path
                raise OSError(exc.errno, exc.strerror, str(self.out)) from None
            if fd is None:
                raise OutputBusyError(
                    f"{self.out}: being written by {who}; wait for it to finish (a killed process releases it)"
                )
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                write_holder(fd, self.owner)
                self._fd = fd
                return self
            os.close(fd)  # the file was removed by the holder that just released it: lock the new one
        raise OSError(f"{self.path}: could not be locked")

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            with contextlib.suppress(OSError):
                os.unlink(self.path)
            os.close(fd)
