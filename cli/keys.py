"""Key presses from the terminal, for the commands that drive a rig (``record`` and ``rollout`` on hardware).

The libraries take any ``KeySource`` (``magvla_data.rig.interfaces``): a ``poll()`` that returns the next key
pressed, or None, without blocking. Tests hand them scripted keys; here is the terminal's.
"""

from __future__ import annotations

import os
import select
import sys
from typing import Any


class TerminalKeys:
    """Single key presses from the terminal (cbreak mode while recording)."""

    def __init__(self) -> None:
        self._fd = sys.stdin.fileno() if sys.stdin.isatty() else None
        self._saved: Any = None

    def __enter__(self) -> TerminalKeys:
        if self._fd is not None:
            import termios
            import tty

            self._saved = termios.tcgetattr(self._fd)
            tty.setcbreak(self._fd)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None and self._saved is not None:
            import termios

            termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)

    def poll(self) -> str | None:
        if self._fd is None or not select.select([self._fd], [], [], 0)[0]:
            return None
        return os.read(self._fd, 1).decode(errors="ignore").lower() or None
