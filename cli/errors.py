"""One clear line and exit code 2 for bad input; never a traceback."""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import wraps

import typer

EXIT_BAD_INPUT = 2


class UserError(Exception):
    """A problem with what the user asked for (a path, a value); the message names the file and the cause."""


def fail(message: str) -> typer.Exit:
    """Print ``magvla: error: message`` on stderr and return the Exit to raise."""
    print(f"magvla: error: {message}", file=sys.stderr)
    return typer.Exit(EXIT_BAD_INPUT)


def user_errors[**P, R](func: Callable[P, R]) -> Callable[P, R]:
    """Turn UserError / ValueError / OSError raised by a command into one line and exit code 2."""

    @wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return func(*args, **kwargs)
        except (UserError, ValueError) as exc:
            raise fail(str(exc)) from None
        except OSError as exc:
            where = f"{exc.filename}: " if exc.filename else ""
            raise fail(f"{where}{exc.strerror or exc}") from None

    return wrapper
