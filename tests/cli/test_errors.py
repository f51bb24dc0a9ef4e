"""Errors by cause (cli/errors.py): bad input exit 2, the environment exit 1, a bug exit 70 with its traceback kept,
a reader that left the pipe: silence. Each one line, never a traceback unless MAGVLA_DEBUG=1."""

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cli.main import main
from magvla_data.errors import BadInput
from magvla_data.record.session import Session

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def raw(tmp_path: Path) -> Path:
    Session.open(tmp_path / "RAW").close()
    return tmp_path / "RAW"


def _raising(exc: BaseException):
    def rows(*_args: object, **_kwargs: object) -> list:
        raise exc

    return rows


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


def test_bad_input_is_one_line_and_exit_2(raw: Path, monkeypatch, capsys) -> None:
    monkeypatch.setattr("cli.episodes.episode_rows", _raising(BadInput(f"{raw}/session.json: episode 3: bad")))
    assert main(["episodes", str(raw), "--json"]) == 2
    assert _lines(capsys.readouterr().err) == [f"magvla: error: {raw}/session.json: episode 3: bad"]


@pytest.mark.parametrize(
    ("err", "code", "says"),
    [
        (OSError(errno.ENOSPC, "No space left on device"), 1, "disk full"),
        (OSError(errno.EROFS, "Read-only file system"), 1, "read-only file system"),
        (PermissionError(errno.EACCES, "Permission denied"), 1, "Permission denied"),
        (OSError(None, "pyarrow: No space left on device"), 1, "disk full"),  # a library lost the errno
    ],
    ids=["disk-full", "read-only", "permission", "errno-lost"],
)
def test_the_environment_names_the_path_and_exits_1(raw: Path, monkeypatch, capsys, err, code, says) -> None:
    err.filename = str(raw / "out.json")
    monkeypatch.setattr("cli.episodes.episode_rows", _raising(err))
    assert main(["episodes", str(raw)]) == code
    lines = _lines(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith(f"magvla: error: {raw / 'out.json'}: ") and says in lines[0]


def test_a_missing_path_is_bad_input_only_when_the_user_named_it(raw: Path, tmp_path: Path, monkeypatch, capsys):
    monkeypatch.setenv("MAGVLA_CRASH_DIR", str(tmp_path / "crashes"))
    given = FileNotFoundError(errno.ENOENT, "No such file or directory", str(raw))
    monkeypatch.setattr("cli.episodes.episode_rows", _raising(given))
    assert main(["episodes", str(raw)]) == 2
    assert _lines(capsys.readouterr().err) == [f"magvla: error: {raw}: No such file or directory"]
    # a file magvla expected of itself (inside the folder the user named) that is not there is a bug
    internal = FileNotFoundError(errno.ENOENT, "No such file or directory", str(raw / "metrics.jsonl"))
    monkeypatch.setattr("cli.episodes.episode_rows", _raising(internal))
    assert main(["episodes", str(raw)]) == 70
    assert "internal error" in capsys.readouterr().err


@pytest.mark.parametrize(
    "bug",
    [ValueError("operands could not be broadcast"), KeyError("frames"), TypeError("'NoneType' object"), OSError()],
    ids=["ValueError", "KeyError", "TypeError", "bare-OSError"],
)
def test_a_bug_is_never_dressed_as_bad_input(raw: Path, tmp_path: Path, monkeypatch, capsys, bug) -> None:
    monkeypatch.setenv("MAGVLA_CRASH_DIR", str(tmp_path / "crashes"))
    monkeypatch.delenv("MAGVLA_DEBUG", raising=False)
    monkeypatch.setattr("cli.episodes.episode_rows", _raising(bug))
    code = main(["episodes", str(raw)])
    lines = _lines(capsys.readouterr().err)
    assert code == 70  # an OSError with no errno (a library's "cannot read this") is no refusal of the machine
    assert len(lines) == 1 and lines[0].startswith("magvla: internal error") and type(bug).__name__ in lines[0]
    (report,) = (tmp_path / "crashes").iterdir()
    assert str(report) in lines[0]
    text = report.read_text()
    assert "Traceback (most recent call last)" in text and "in rows" in text and "episodes" in text.splitlines()[0]


def test_magvla_debug_prints_the_traceback(raw: Path, tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("MAGVLA_CRASH_DIR", str(tmp_path / "crashes"))
    monkeypatch.setenv("MAGVLA_DEBUG", "1")
    monkeypatch.setattr("cli.episodes.episode_rows", _raising(ZeroDivisionError("division by zero")))
    assert main(["episodes", str(raw)]) == 70
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and err.rstrip().splitlines()[-1].startswith("magvla: internal")


def test_a_library_bug_raising_valueerror_is_exit_70_not_2(raw: Path, tmp_path: Path, monkeypatch, capsys) -> None:
    """The old classification turned every ValueError into "bad input": a numpy error deep inside read as the
    user's mistake."""
    monkeypatch.setenv("MAGVLA_CRASH_DIR", str(tmp_path / "crashes"))

    def broken(*_a: object, **_k: object) -> None:
        import numpy as np

        np.zeros(3) + np.zeros(4)  # a bug: ValueError from numpy

    monkeypatch.setattr("cli.episodes.episode_rows", lambda *a, **k: broken())
    assert main(["episodes", str(raw)]) == 70
    assert "operands could not be broadcast" in capsys.readouterr().err


def test_a_reader_that_leaves_the_pipe_gets_silence(raw: Path) -> None:
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    cmd = f"{sys.executable} -m cli.main episodes {raw} --json | head -c 0"
    done = subprocess.run(["bash", "-c", f"set -o pipefail; {cmd}"], env=env, capture_output=True, text=True)
    assert done.stderr == ""
    cmd = f"{sys.executable} -m cli.main --help | head -c 10"
    done = subprocess.run(["bash", "-c", cmd], env=env, capture_output=True, text=True)
    assert done.stderr == "" and len(done.stdout) == 10
