"""Outputs appear whole or not at all; temp names fit the filesystem; stale partial outputs are cleaned."""

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from magvla_data.atomic import NAME_MAX, partial_path, remove_stale_partials, temp_name, write_atomic


def test_temp_names_fit_whenever_the_real_name_fits(tmp_path: Path) -> None:
    long = tmp_path / ("d" * 245)
    for tag in ("tmp", f"partial-{os.getpid()}", "old-4194304"):
        name = temp_name(long, tag).name
        assert len(name) <= NAME_MAX and name.startswith(".") and name.endswith(tag)
    assert temp_name(tmp_path / "DS", "tmp").name == ".DS.tmp"
    partial_path(long).mkdir()  # the filesystem takes it


def test_a_failed_write_leaves_the_old_file_and_no_temp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "session.json"
    write_atomic(target, "old")

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError):
        write_atomic(target, "new")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["session.json"]


def test_only_partials_of_dead_builders_are_removed(tmp_path: Path) -> None:
    out = tmp_path / "DS"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = temp_name(out, f"partial-{int(dead.stdout)}")
    stale.mkdir()
    live = temp_name(out, f"partial-{os.getppid()}")  # a running process
    live.mkdir()
    other = temp_name(tmp_path / "OTHER", f"partial-{int(dead.stdout)}")
    other.mkdir()
    assert remove_stale_partials(out) == [stale]
    assert not stale.exists() and live.exists() and other.exists()


def test_a_folder_output_appears_whole_or_not_at_all(tmp_path: Path) -> None:
    from magvla_data.atomic import folder_output

    out = tmp_path / "DS"
    with folder_output(out) as partial:
        (partial / "a.txt").write_text("first")
        assert not out.exists()  # nothing at out while it is built
    assert (out / "a.txt").read_text() == "first"
    with pytest.raises(RuntimeError), folder_output(out) as partial:
        (partial / "a.txt").write_text("half")
        raise RuntimeError("the build failed midway")
    assert (out / "a.txt").read_text() == "first"  # the old output stays
    with folder_output(out, replace=True) as partial:  # the caller's --overwrite
        (partial / "b.txt").write_text("second")
    assert sorted(p.name for p in out.iterdir()) == ["b.txt"]  # replaced as a whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["DS"]  # no partial or old folder left beside it
