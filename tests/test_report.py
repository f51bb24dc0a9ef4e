"""magvla report: markdown plus one PNG strip per episode, flagged episodes first, for simulated and hardware
sessions; it appears complete or not at all."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
from typer.testing import CliRunner

from cli.main import app
from magvla_data.record.session import Session
from magvla_data.review.timeline import tick_to_px
from tests.synthetic import regular, write_episode

runner = CliRunner()


def test_report_of_a_simulated_session_flags_first_and_draws_every_episode(sim_raw: Path, tmp_path: Path) -> None:
    raw = Path(shutil.copytree(sim_raw, tmp_path / "RAW"))
    assert runner.invoke(app, ["episodes", "reject", str(raw), "--episode", "2", "--reason", "blurred"]).exit_code == 0
    result = runner.invoke(app, ["report", str(raw), "--out", str(tmp_path / "QA"), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["episodes"] == 4 and "RAW/episode_000002" in summary["flagged"]
    report = json.loads((tmp_path / "QA" / "report.json").read_text())
    keys = [r["key"] for r in report["rows"]]
    flagged = [r["key"] for r in report["rows"] if r["flags"]]
    assert keys[: len(flagged)] == flagged  # flagged episodes first
    assert any(f.startswith("rejected: blurred") for f in report["rows"][keys.index("RAW/episode_000002")]["flags"])
    assert any("timeout" in f for r in report["rows"] for f in r["flags"])  # 10 s episodes end by --max-duration
    readme = (tmp_path / "QA" / "README.md").read_text()
    assert readme.index("## RAW/episode_000002") < readme.index("## " + keys[-1]) or keys[-1] == "RAW/episode_000002"
    for row in report["rows"]:
        png = tmp_path / "QA" / row["png"]
        assert f"]({row['png']})" in readme
        image = mpimg.imread(png)
        assert image.shape[0] > 200 and image.shape[1] > 1000 and image.std() > 0.05  # a drawn strip, not blank
    again = runner.invoke(app, ["report", str(raw), "--out", str(tmp_path / "QA")])
    assert again.exit_code == 2 and "pass --overwrite" in again.stderr
    assert runner.invoke(app, ["report", str(raw), "--out", str(tmp_path / "QA"), "--overwrite"]).exit_code == 0
    other = tmp_path / "notes"
    other.mkdir()
    refused = runner.invoke(app, ["report", str(raw), "--out", str(other), "--overwrite"])
    assert refused.exit_code == 2 and "not a magvla report" in refused.stderr


def test_the_simulator_maps_ticks_onto_the_image_and_hardware_sessions_are_drawn_in_ticks(tmp_path: Path) -> None:
    from magvla_data.record.reader import read_episode

    session = Session.open(tmp_path / "HW", backend="hardware")
    write_episode(session, "B", regular(2.0))
    path = session.path_of(session.episodes[0])
    (path.with_suffix(".labels.json")).unlink()  # a hardware session not labelled yet: flagged, still drawn
    result = runner.invoke(app, ["report", str(tmp_path / "HW"), "--out", str(tmp_path / "QA"), "--json"])
    assert result.exit_code == 0, result.output
    row = json.loads((tmp_path / "QA" / "report.json").read_text())["rows"][0]
    assert "labels: none" in row["flags"] and (tmp_path / "QA" / row["png"]).is_file()
    assert tick_to_px(read_episode(path, with_frames=False).meta) is None
    meta = {
        "rig_config": {
            "mount_origin_um": [[100, 200], [300, 400]],
            "manipulator": {"um_per_tick": 2.0},
            "render": {"um_per_px": 5.0},
        }
    }
    to_px = tick_to_px(meta)
    assert to_px is not None and list(to_px(1, np.array([10.0, 20.0]))) == [64.0, 88.0]


def test_two_sessions_of_the_same_folder_name_keep_their_own_strips(tmp_path: Path) -> None:
    from magvla_data.record.session import Session
    from magvla_data.report import write_report
    from tests.synthetic import regular, write_episode

    roots = []
    for lab in ("lab-a", "lab-b"):
        raw = Session.open(tmp_path / lab / "RAW")
        write_episode(raw, "A", regular(1.0))
        roots.append(tmp_path / lab / "RAW")
    write_report(roots, tmp_path / "QA")
    summary = json.loads((tmp_path / "QA" / "report.json").read_text())
    pngs = [row["png"] for row in summary["rows"]]
    assert len(pngs) == 2 and len(set(pngs)) == 2 and all((tmp_path / "QA" / p).is_file() for p in pngs)
