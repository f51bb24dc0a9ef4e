"""Paths read from a file stay inside that file's folder.

A session, a dataset or a run folder may come from anywhere (a collaborator, a download). Every path magvla reads
from one of their files (a manifest entry, LeRobot's ``video_path`` template, a quarantine record) goes through
``inside``: an absolute path, a ``..`` part or a symlink that resolves outside the folder is refused, naming the
file and the entry, before anything is read, moved, linked or written there.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath

from magvla_data.errors import BadInput

__all__ = ["OutsideFolderError", "inside", "plain_name"]


class OutsideFolderError(BadInput):
    """A path read from a file that leads outside the folder it belongs to."""


def inside(root: Path, relative: object, where: str) -> Path:
    """``root / relative``, refused unless it stays inside ``root`` (``where``: "FILE: entry", for the message).

    Links are followed as far as they exist: a symlink inside ``root`` that points outside is refused too.
    """
    if not isinstance(relative, str) or not relative or "\0" in relative or "\\" in relative:
        raise OutsideFolderError(f"{where}: {relative!r} is not a relative path inside {root}")
    parts = PurePosixPath(relative)
    if parts.is_absolute() or ".." in parts.parts:
        raise OutsideFolderError(f"{where}: {relative!r} leads outside {root} (absolute or '..'); refused")
    root = Path(root)
    path = root / parts
    real, real_root = path.resolve(), root.resolve()
    if real != real_root and not real.is_relative_to(real_root):
        raise OutsideFolderError(f"{where}: {relative!r} is a link to {real}, outside {root}; refused")
    return path


def plain_name(name: object, where: str) -> str:
    """``name`` if it is one file name (no folder part, not hidden, not ``.``/``..``); else OutsideFolderError."""
    if not isinstance(name, str) or not name or name.startswith(".") or "/" in name or "\\" in name or "\0" in name:
        raise OutsideFolderError(f"{where}: {name!r} is not a plain file name")
    return name
