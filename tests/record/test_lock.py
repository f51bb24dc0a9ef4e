"""One owner per session: while a recorder runs, nothing else changes the session; a kill -9 frees it at once."""

import hashlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from cli.main import main
from magvla_data.record.lock import LOCK_FILE, SessionBusyError, SessionLock, holder
from magvla_data.record.session import Session

ROOT = Path(__file__).resolve().parents[2]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_lock_names_its_owner_and_refuses_a_second_one(tmp_path: Path) -> None:
    session = Session.open(tmp_path / "raw", owner="magvla record")
    assert holder(tmp_path / "raw") == f"magvla record (pid {os.getpid()})"
    with pytest.raises(SessionBusyError, match=rf"raw: in use by magvla record \(pid {os.getpid()}\)"):
        SessionLock.acquire(tmp_path / "raw", "magvla recover")
    with pytest.raises(SessionBusyError):
        Session.open(tmp_path / "raw", owner="magvla label-phases")
    reader = Session.open(tmp_path / "raw")  # a reader gets a snapshot and changes nothing
    assert reader.live_owner == f"magvla record (pid {os.getpid()})"
    with pytest.raises(SessionBusyError):
        reader.recover()
    session.close()
    assert holder(tmp_path / "raw") is None
    Session.open(tmp_path / "raw", owner="magvla recover").close()


def test_a_reader_never_recovers_a_live_episode(tmp_path: Path) -> None:
    with Session.open(tmp_path / "raw", owner="magvla record") as session:
        entry = session.begin("A", 0, 0)
        session.path_of(entry).write_bytes(b"\x89MCAP0\r\n")  # in flight: not even a header yet
        snapshot = Session.open(tmp_path / "raw")
        assert snapshot.episodes[0].status == "recording" and not snapshot.recovered
        assert session.path_of(entry).read_bytes() == b"\x89MCAP0\r\n"
    assert Session.open(tmp_path / "raw").episodes[0].status == "aborted"  # orphaned now: recovered


@pytest.mark.slow
def test_commands_that_would_change_a_live_session_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import rerun  # noqa: F401 - imported before the clock starts: the checks below must fit in episode 1

    raw = tmp_path / "RAW"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    child = subprocess.Popen(
        [sys.executable, str(Path(__file__).with_name("_live_child.py")), str(raw)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert child.stdout is not None
        for line in child.stdout:  # wait until episode 0 is finished and episode 1 is in flight
            if line.split()[0] == "1":
                break
        finished = raw / "episode_000000.mcap"
        before = _sha(finished)
        for argv in (
            ["recover", str(raw)],
            ["record", "--out", str(raw), "--max-duration", "1"],
            ["label-phases", str(raw)],
            ["label-phases", str(finished)],
        ):
            assert main(argv) == 2, argv
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and str(raw) in err[0] and f"pid {child.pid}" in err[0], (argv, err)
            assert "Traceback" not in err[0]
        snapshot = Session.open(raw)  # what a reader (build-dataset, inspect) sees
        assert snapshot.live_owner is not None and str(child.pid) in snapshot.live_owner
        assert [e.status for e in snapshot.episodes] == ["timeout", "recording"]
        assert main(["inspect", str(raw), "--episode", "1", "--save", str(tmp_path / "x.rrd")]) == 2
        assert "being recorded" in capsys.readouterr().err and not (tmp_path / "x.rrd").exists()
        assert _sha(finished) == before
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    assert holder(raw) is None  # the kill released the lock: nothing stale
    assert main(["recover", str(raw)]) == 0
    capsys.readouterr()
    session = Session.open(raw)
    assert [e.status for e in session.episodes] == ["timeout", "recovered"]
    assert _sha(finished) == before
    assert (raw / LOCK_FILE).is_file()


def test_a_session_on_read_only_media_is_read_as_it_is(tmp_path: Path) -> None:
    mnt = tmp_path / "ro"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        session = Session.open(mnt / "raw")
        session.begin("A", 0, 0)  # an entry left recording; its file never came
        (mnt / "raw" / LOCK_FILE).unlink()
        subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True)
        snapshot = Session.open(mnt / "raw")  # no lock file can be made: read as it is, change nothing
        assert snapshot.episodes[0].status == "recording" and snapshot.live_owner is None
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)
