from pathlib import Path

import pytest
from rerun.experimental import RrdReader
from typer.testing import CliRunner

from cli.main import app
from magvla_data.inspect import InspectError, resolve

runner = CliRunner()


def _entities(rrd: Path) -> set[str]:
    return set(RrdReader(str(rrd)).store().schema().entity_paths())


def test_raw_episode_recording_has_video_arms_phase_and_prompt(sim_raw: Path, tmp_path: Path) -> None:
    out = tmp_path / "raw.rrd"
    result = runner.invoke(app, ["inspect", str(sim_raw), "--episode", "1", "--save", str(out)])
    assert result.exit_code == 0, result.output
    entities = _entities(out)
    for e in (
        "/microscope",
        "/arms/left/x",
        "/arms/right/y",
        "/trajectory/left",
        "/haptic/left/x",
        "/phase/label",
        "/phase/ground_truth",
        "/prompt",
    ):
        assert e in entities, e
    assert out.stat().st_size < 40e6  # compressed frames, not raw pixels


def test_dataset_episode_recording_uses_the_mp4(sim_raw: Path, tmp_path: Path) -> None:
    ds = tmp_path / "DS"
    assert runner.invoke(app, ["build-dataset", str(sim_raw), "--out", str(ds), "--include-timeout"]).exit_code == 0
    out = tmp_path / "ds.rrd"
    result = runner.invoke(app, ["inspect", str(ds / "train"), "--episode", "1", "--save", str(out)])
    assert result.exit_code == 0, result.output
    entities = _entities(out)
    for e in ("/microscope", "/arms/left/x", "/action/dx_left", "/phase/label", "/prompt", "/trajectory/right"):
        assert e in entities, e
    assert out.stat().st_size < 5e6


def test_bad_paths_are_explained(tmp_path: Path) -> None:
    with pytest.raises(InspectError, match="not a raw session"):
        resolve(tmp_path, 0)
    result = runner.invoke(app, ["inspect", str(tmp_path), "--save", str(tmp_path / "x.rrd")])
    assert result.exit_code == 2 and "not a raw session" in result.stderr
    result = runner.invoke(app, ["inspect", str(tmp_path)])
    assert result.exit_code == 2 and "choose exactly one" in result.stderr
