"""One writer per output (atomic.OutputLock): every command that writes a folder or a file refuses a second writer
in one line naming the first one's pid, and never renames over an output that appeared meanwhile."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cli.main import main
from magvla_data.atomic import OutputLock, folder_output, temp_name
from magvla_data.errors import OutputBusyError

ROOT = Path(__file__).resolve().parents[1]
HOLD = """
import sys, time
from pathlib import Path
from magvla_data.atomic import OutputLock
with OutputLock(Path(sys.argv[1]), "magvla build-dataset"):
    print("held", flush=True)
    time.sleep(120)
"""


def _holder(out: Path) -> subprocess.Popen:
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], env=env, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


def test_a_second_writer_is_refused_naming_the_first_and_a_kill_releases(tmp_path: Path) -> None:
    out = tmp_path / "DS"
    proc = _holder(out)
    try:
        with pytest.raises(OutputBusyError, match=rf"DS: being written by magvla build-dataset \(pid {proc.pid}\)"):
            OutputLock(out, "magvla build-dataset").__enter__()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    with OutputLock(out, "magvla build-dataset"):  # the kill released it: nothing stale
        assert temp_name(out, "lock").is_file()
    assert not temp_name(out, "lock").exists() and not out.exists()  # released: no lock file left either


def test_locks_taken_one_after_another_never_overlap(tmp_path: Path) -> None:
    """The lock file is removed at release; a writer that opened the old file meanwhile retries on the new one."""
    out = tmp_path / "OUT"
    for _ in range(50):
        with OutputLock(out, "a"), pytest.raises(OutputBusyError):
            OutputLock(out, "b").__enter__()


def test_a_folder_that_appears_meanwhile_is_not_renamed_over(tmp_path: Path) -> None:
    out = tmp_path / "OUT"
    refused = pytest.raises(OutputBusyError, match="appeared while this output was written; not replaced")
    with refused, folder_output(out) as partial:
        (partial / "new").write_text("mine")
        out.mkdir()
        (out / "theirs").write_text("theirs")
    assert [p.name for p in out.iterdir()] == ["theirs"]
    assert [p.name for p in tmp_path.iterdir()] == ["OUT"]  # the partial is gone
    with folder_output(out, replace=True) as partial:  # --overwrite
        (partial / "new").write_text("mine")
    assert [p.name for p in out.iterdir()] == ["new"]


@pytest.fixture(scope="module")
def tiny_policy(tiny_run: Path) -> Path:
    return tiny_run / "policy"


@pytest.mark.parametrize(
    "command",
    [
        ["build-dataset", "{raw}", "--out", "{out}"],
        ["report", "{raw}", "--out", "{out}"],
        ["train", "{ds}", "--out", "{out}", "--preset", "cpu-tiny", "--steps", "1"],
        ["train", "{ds}", "--out", "{out}", "--preset", "cpu-tiny", "--steps", "1", "--resume"],
        ["export", "{policy}", "--out", "{out}"],
        ["inspect", "{raw}", "--episode", "0", "--save", "{out}.rrd"],
    ],
    ids=["build-dataset", "report", "train", "train-resume", "export", "inspect-save"],
)
def test_every_writer_refuses_an_output_another_process_writes(
    command: list[str], sim_raw: Path, sim_ds: Path, tiny_policy: Path, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "OUT"
    target = Path(f"{out}.rrd") if command[0] == "inspect" else out
    proc = _holder(target)
    try:
        argv = [a.format(raw=sim_raw, ds=sim_ds, policy=tiny_policy, out=out) for a in command]
        started = time.monotonic()
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"being written by magvla build-dataset (pid {proc.pid})" in err[0], err
        assert time.monotonic() - started < 30  # refused before the work, not after it
        assert not target.exists()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
