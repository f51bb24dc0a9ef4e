"""magvla's errors, by cause: what the user gave is wrong, or the machine refused, or magvla has a bug.

- ``BadInput`` (and its subclasses, one per component: ``SessionError``, ``DatasetBuildError``, ...): a path, a
  value or a file's content that magvla cannot use. The message names the file (and entry, field) and the cause.
  The command line prints it as one line and exits 2.
- ``OSError`` from the environment (disk full, read-only media, permissions): the command line names the path and
  exits 1. A missing path the user named is bad input (exit 2).
- Anything else is a bug: the command line says so in one line, keeps the traceback in a file it names, and exits
  70 (``MAGVLA_DEBUG=1`` prints the traceback too).

``BadInput`` is a ``ValueError`` so that library callers who catch ``ValueError`` keep working; the command line
never treats a plain ``ValueError`` (from numpy, LeRobot or magvla's own bugs) as the user's mistake.
"""

from __future__ import annotations

import errno

__all__ = [
    "BadInput",
    "ConfigError",
    "OutputBusyError",
    "WrongEnvironment",
    "as_environment_error",
    "environment_cause",
]


class BadInput(ValueError):
    """Something the user gave magvla (a path, an option, a file's content) cannot be used; the message says why."""


class ConfigError(BadInput):
    """A configuration field (a dataclass field, an option, a rig.yaml entry) with a value outside its range."""


class OutputBusyError(BadInput):
    """Another process is writing the output folder; the message names it and the holder's pid."""


_ENVIRONMENT = {
    errno.ENOSPC: "disk full",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
}
_TEXTS = {"no space left on device": errno.ENOSPC, "disk quota exceeded": errno.EDQUOT}


def environment_cause(exc: BaseException) -> int | None:
    """The errno of the machine's refusal behind ``exc`` (disk full, read-only, permission), also when a library
    wrapped it (pyarrow's and FFmpeg's errors carry it as text, or as a cause); None when there is none."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in _ENVIRONMENT:
            return exc.errno
        text = str(exc).lower()
        for phrase, code in _TEXTS.items():
            if phrase in text:
                return code
        exc = exc.__cause__ or exc.__context__  # type: ignore[assignment]
    return None


def as_environment_error(exc: BaseException, path: object) -> OSError | None:
    """An OSError naming ``path`` (the output the user gave) for a refusal of the machine behind ``exc``."""
    code = environment_cause(exc)
    if code is None:
        return None
    return OSError(code, _ENVIRONMENT[code], str(path))


class WrongEnvironment(Exception):
    """The installed packages are not the ones magvla was written for; the message names the package, the version
    found and the one needed. The command line prints it as one line and exits 1 (the environment)."""
