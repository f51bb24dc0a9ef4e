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

__all__ = ["BadInput", "ConfigError", "OutputBusyError"]


class BadInput(ValueError):
    """Something the user gave magvla (a path, an option, a file's content) cannot be used; the message says why."""


class ConfigError(BadInput):
    """A configuration field (a dataclass field, an option, a rig.yaml entry) with a value outside its range."""


class OutputBusyError(BadInput):
    """Another process is writing the output folder; the message names it and the holder's pid."""
