"""A real full disk (a small tmpfs): one line naming the file, no zero-length temp files, recover once freed."""

import subprocess
from pathlib import Path

import pytest

from cli.main import main
from magvla_data.record.session import Session


@pytest.fixture
def small_fs(tmp_path: Path):
    """An 8 MiB tmpfs (CI runs as root); skipped where mounting is not allowed."""
    mnt = tmp_path / "fs"
    mnt.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(mnt)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


@pytest.mark.slow
def test_a_full_disk_stops_cleanly_and_recover_restores_the_episode(small_fs: Path, capsys) -> None:
    raw = small_fs / "RAW"
    code = main(["record", "--out", str(raw), "--max-duration", "30", "--jpeg-quality", "95", "--seed", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1, err
    assert "episode_000000.mcap: disk full" in err[0] and f"magvla recover {raw}" in err[0]
    leftovers = [p for p in small_fs.rglob("*") if p.is_file() and (p.stat().st_size == 0 or ".tmp" in p.name)]
    assert leftovers == []
    assert Session._load(raw).episodes[0].status == "recording"  # left for recover, nothing half-done
    subprocess.run(["mount", "-o", "remount,size=64m", str(small_fs)], check=True)
    assert main(["recover", str(raw)]) == 0
    capsys.readouterr()
    entry = Session.open(raw).episodes[0]
    assert entry.status == "recovered" and entry.frames >= 10 and entry.quarantined
    # the manifest could not take the reason while the disk was full; recover says what it found
    assert entry.reason is not None and "kept everything that reached the disk" in entry.reason
