"""Errors by cause, each one line on stderr (magvla_data/errors.py says which is which).

    bad input (BadInput, a missing path)            magvla: error: ...                     exit 2
    the environment (disk full, read-only, denied)  magvla: error: PATH: ...               exit 1
    the wrong version of a package (WrongEnvironment) magvla: error: ...                   exit 1
    a bug (anything else)                           magvla: internal error: ... (traceback kept in FILE)   exit 70
    the reader of stdout left (| head)              nothing                                exit 0

``MAGVLA_DEBUG=1`` prints a bug's traceback as well.
"""

from __future__ import annotations

import contextlib
import errno
import os
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from functools import wraps
from pathlib import Path

import click
import typer
from typer._click import exceptions as _typer_click

from magvla_data.errors import BadInput, WrongEnvironment, environment_cause

EXIT_BAD_INPUT = 2
EXIT_ENVIRONMENT = 1
EXIT_BUG = 70

# errnos that say the machine refused (space, media, permissions, hardware), not that the user named a wrong path
_ENVIRONMENT_ERRNOS = {
    errno.ENOSPC,
    errno.EDQUOT,
    errno.EROFS,
    errno.EACCES,
    errno.EPERM,
    errno.EIO,
    errno.EMFILE,
    errno.ENFILE,
    errno.ENOMEM,
    errno.EBUSY,
    errno.ETXTBSY,
    errno.EFBIG,
}


# what the command line itself handles (exits, usage errors, Ctrl-C): passed on as they are
PASS_THROUGH: tuple[type[BaseException], ...] = (
    typer.Exit,
    typer.Abort,
    click.exceptions.Exit,
    click.ClickException,
    click.exceptions.Abort,
    _typer_click.ClickException,
)


command_line: list[str] = []  # the arguments of the running command (cli.main sets it), for the crash report


class UserError(BadInput):
    """A problem with what the user asked for (a path, a value); the message names the file and the cause."""


def fail(message: str, code: int = EXIT_BAD_INPUT) -> typer.Exit:
    """Print ``magvla: error: message`` on stderr and return the Exit to raise."""
    print(f"magvla: error: {message}", file=sys.stderr)
    return typer.Exit(code)


def os_error_line(exc: OSError) -> str:
    """``PATH: cause`` of an OSError (the path the system call was given, as the user wrote it where it came in)."""
    where = f"{exc.filename}: " if exc.filename else ""
    cause = exc.strerror or str(exc)
    code = exc.errno if exc.errno is not None else environment_cause(exc)
    if code in (errno.ENOSPC, errno.EDQUOT):
        cause = "disk full (free some space and run the command again)"
    elif code == errno.EROFS:
        cause = "read-only file system"
    return f"{where}{cause}"


def is_environment(exc: OSError) -> bool:
    """Whether an OSError is the machine refusing (exit 1): its errno says so, or the text of a library that lost
    the errno does ("No space left on device"). An OSError without either (a library's "cannot read this") is not
    the environment."""
    return exc.errno in _ENVIRONMENT_ERRNOS or environment_cause(exc) is not None


def crash_report(exc: BaseException) -> Path | None:
    """Write the traceback of a bug to a file (``$MAGVLA_CRASH_DIR``, else the temp folder); its path, or None."""
    folder = Path(os.environ.get("MAGVLA_CRASH_DIR") or Path(tempfile.gettempdir()) / "magvla-crashes")
    text = "".join(traceback.format_exception(exc))
    try:
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"crash-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.txt"
        path.write_text(f"magvla {' '.join(command_line or sys.argv[1:])}\n\n{text}")
    except OSError:
        return None
    return path


def report_bug(exc: BaseException) -> int:
    """Say that magvla has a bug, in one line naming where the traceback is; the exit code for it."""
    path = crash_report(exc)
    debug = os.environ.get("MAGVLA_DEBUG", "") not in ("", "0")
    if debug or path is None:
        traceback.print_exception(exc, file=sys.stderr)
    where = f"the traceback is in {path}" if path is not None else "the traceback is above"
    summary = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
    print(
        f"magvla: internal error (a bug in magvla, not your input): {summary}; {where}; "
        "please report it (MAGVLA_DEBUG=1 prints it)",
        file=sys.stderr,
    )
    return EXIT_BUG


def classify(exc: BaseException, given: list[Path] | None = None) -> typer.Exit:
    """The one line and the Exit for an exception a command raised (see the table at the top); ``given``: the
    paths the user passed (the command's path options), else the words of the command line."""
    if isinstance(exc, BadInput):
        return fail(str(exc))
    if isinstance(exc, WrongEnvironment):
        return fail(str(exc), EXIT_ENVIRONMENT)
    if isinstance(exc, BrokenPipeError):
        _silence_stdout()
        return typer.Exit(0)
    if isinstance(exc, OSError) and is_environment(exc):
        return fail(os_error_line(exc), EXIT_ENVIRONMENT)
    if isinstance(exc, OSError) and _names_a_given_path(exc, given):
        return fail(os_error_line(exc), EXIT_BAD_INPUT)
    return typer.Exit(report_bug(exc))  # a file magvla expected of itself was not there: a bug, not the user's


def _names_a_given_path(exc: OSError, given: list[Path] | None) -> bool:
    """Whether a missing-path error is about a path the user gave (or the folder it was to go in)."""
    if exc.filename is None:
        return False
    words = given if given is not None else [Path(a) for a in command_line if a and not a.startswith("-")]
    try:
        named = Path(os.fsdecode(exc.filename)).resolve()
        paths = {p.resolve() for p in words}
    except (OSError, ValueError, RuntimeError):
        return False
    return named in paths or any(named == g.parent for g in paths)


def _paths_in(values: object) -> list[Path]:
    """The paths among a command's arguments (a Path, or a list of them)."""
    out: list[Path] = []
    for v in values if isinstance(values, list | tuple) else [values]:
        if isinstance(v, Path):
            out.append(v)
        elif isinstance(v, list | tuple):
            out.extend(x for x in v if isinstance(x, Path))
    return out


def user_errors[**P, R](func: Callable[P, R]) -> Callable[P, R]:
    """Run a command, turning what it raises into one line and the exit code of its cause."""

    @wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return func(*args, **kwargs)
        except PASS_THROUGH:
            raise
        except Exception as exc:
            raise classify(exc, _paths_in([*args, *kwargs.values()])) from None

    return wrapper


def _silence_stdout() -> None:
    """After a broken pipe: point stdout at /dev/null so the interpreter's final flush says nothing."""
    with contextlib.suppress(OSError, ValueError):
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
