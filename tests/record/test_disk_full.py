"""A real full disk (a small tmpfs): one line naming the file, no zero-length temp files, recover once freed."""

import json
import subprocess
from pathlib import Path

import pytest

from cli.main import main
from magvla_data.record.session import Session


@pytest.fixture
def small_fs(tmpfs) -> Path:
    """An 8 MiB tmpfs."""
    return tmpfs("8m")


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


def _leftovers(folder: Path) -> list[Path]:
    """Temporaries, partial folders and empty files a failed writer left behind."""
    return [
        p
        for p in folder.rglob("*")
        if ".partial" in p.name or ".tmp" in p.name or ".lock" in p.name or (p.is_file() and p.stat().st_size == 0)
    ]


@pytest.mark.slow
def test_a_full_disk_under_train_names_the_run_leaves_no_partial_and_resumes(sim_ds: Path, tmpfs, capsys) -> None:
    mnt = tmpfs("16m")  # room for one checkpoint (11 MB with the cpu-tiny preset), not two
    run = mnt / "RUN"
    argv = ["train", str(sim_ds), "--out", str(run), "--preset", "cpu-tiny", "--steps", "3", "--save-every", "1"]
    argv += ["--batch-size", "4", "--micro-batch", "2", "--eval-every", "3"]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"magvla: error: {run}: disk full"), err
    assert "Traceback" not in err[0] and _leftovers(mnt) == []
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["step-000001"]  # whole, usable
    subprocess.run(["mount", "-o", "remount,size=64m", str(mnt)], check=True)
    assert main([*argv, "--resume"]) == 0
    assert json.loads((run / "train_summary.json").read_text())["resumed_from"] == 1


@pytest.mark.slow
def test_a_full_disk_under_build_dataset_names_the_output_and_leaves_nothing(sim_raw: Path, tmpfs, capsys) -> None:
    mnt = tmpfs("300k")
    assert main(["build-dataset", str(sim_raw), "--out", str(mnt / "DS"), "--include-timeout"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"magvla: error: {mnt / 'DS'}: disk full"), err
    assert list(mnt.iterdir()) == []  # no partial dataset, no temp file, no lock


@pytest.mark.slow
def test_a_read_only_output_is_one_line_naming_it(sim_raw: Path, tmpfs, capsys) -> None:
    mnt = tmpfs("1m")
    subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True)
    for argv in (
        ["inspect", str(sim_raw), "--episode", "0", "--save", str(mnt / "x.rrd")],
        ["build-dataset", str(sim_raw), "--out", str(mnt / "DS")],
        ["report", str(sim_raw), "--out", str(mnt / "QA")],
    ):
        assert main(argv) == 1, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(mnt) in err[0] and "read-only file system" in err[0], (argv, err)
