"""The terminal's keys (cli/keys.py): single presses from a pseudo-terminal, and nothing from a pipe."""

import os
import pty
import sys

from cli.keys import TerminalKeys


def test_keys_typed_on_a_terminal_are_read_one_at_a_time_and_lowercased(monkeypatch) -> None:
    leader, follower = pty.openpty()
    with os.fdopen(follower, "r") as tty_in:
        monkeypatch.setattr(sys, "stdin", tty_in)
        with TerminalKeys() as keys:
            assert keys.poll() is None  # nothing typed: never blocks
            os.write(leader, b"Sq")
            seen = [keys.poll() for _ in range(50)]
        assert [k for k in seen if k is not None][:2] == ["s", "q"]
    os.close(leader)


def test_a_pipe_gives_no_keys(monkeypatch) -> None:
    read, write = os.pipe()
    os.write(write, b"q")
    with os.fdopen(read, "r") as piped:
        monkeypatch.setattr(sys, "stdin", piped)
        with TerminalKeys() as keys:
            assert keys.poll() is None  # not a terminal: the operator's keys are not read from a pipe
    os.close(write)
