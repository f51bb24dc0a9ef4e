import shutil
from pathlib import Path

import numpy as np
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


def test_dataset_episode_recording_uses_the_mp4(sim_ds: Path, tmp_path: Path) -> None:
    ds = tmp_path / "DS"
    shutil.copytree(sim_ds, ds)  # sim_raw as build-dataset --include-timeout builds it (the shared one stays as it is)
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


def test_dataset_episode_embeds_only_its_own_span_of_the_video(sim_ds: Path, tmp_path: Path) -> None:
    """The split's MP4 holds every episode; inspect cuts this episode's span out (packets copied, frames equal)."""
    import av
    import pandas as pd

    from magvla_data.dataset.build import load_split
    from magvla_data.inspect import episode_video

    ds = tmp_path / "DS"
    shutil.copytree(sim_ds, ds)
    root = ds / "train"
    meta = pd.concat(pd.read_parquet(p) for p in sorted((root / "meta" / "episodes").rglob("*.parquet")))
    assert len(meta) >= 2
    row = meta[meta["episode_index"] == 1].iloc[0]
    key = "observation.images.microscope"
    video = next((root / "videos" / key).rglob("*.mp4"))
    from_s, to_s = float(row[f"videos/{key}/from_timestamp"]), float(row[f"videos/{key}/to_timestamp"])
    blob, shift_s = episode_video(video, from_s, to_s)
    with av.open(__import__("io").BytesIO(blob)) as clip:
        frames = [f for f in clip.decode(video=0)]
    n = int(row["length"])
    assert n <= len(frames) <= n + 2  # the episode, from the keyframe at or before its start
    assert len(blob) < 0.8 * video.stat().st_size
    first = next(f for f in frames if abs(f.time - (from_s - shift_s)) < 1e-3).to_ndarray(format="rgb24")
    sample = load_split(ds, "train")[int(row["dataset_from_index"])][key]  # LeRobot's own decode of that frame
    expected = (sample.permute(1, 2, 0).numpy() * 255).round()
    assert np.abs(first.astype(float) - expected).mean() < 1.0
    out = tmp_path / "ep1.rrd"
    assert runner.invoke(app, ["inspect", str(root), "--episode", "1", "--save", str(out)]).exit_code == 0
    assert out.stat().st_size < video.stat().st_size


def test_a_trimmed_raw_episode_shows_its_labels_over_the_kept_span(sim_raw: Path, tmp_path: Path) -> None:
    """Labels of a trimmed episode cover its kept span (label-phases labels only that): inspect places them there
    instead of calling them damaged (intervention episodes of rollout --corrections come trimmed)."""
    import shutil

    from magvla_data.labels import label_file
    from magvla_data.record.curation import decide
    from magvla_data.record.session import Session

    raw = tmp_path / "RAW"
    shutil.copytree(sim_raw, raw, ignore=shutil.ignore_patterns(".magvla.lock"))
    session = Session.open(raw)
    entry = session.episodes[1]
    _, state = decide(raw, 1, "trim", episodes={1: entry.duration_s}, start_s=2.0)
    label_file(session.path_of(entry), trim=state.trim)
    out = tmp_path / "trimmed.rrd"
    result = runner.invoke(app, ["inspect", str(raw), "--episode", "1", "--save", str(out)])
    assert result.exit_code == 0, result.output
    assert "labels not shown" not in result.output
    assert "/phase/label" in _entities(out)


def test_a_trimmed_dataset_episode_shows_its_history_only_rows(history_ds: Path, tmp_path: Path) -> None:
    import json

    split = json.loads((history_ds / "split.json").read_text())["episodes"]
    trimmed = split["RAW2/episode_000000"]["episode_index"]
    plain = next(v["episode_index"] for k, v in split.items() if v["split"] == "train" and k.startswith("RAW/"))
    for episode, shown in ((trimmed, True), (plain, False)):
        out = tmp_path / f"ds{episode}.rrd"
        result = runner.invoke(
            app, ["inspect", str(history_ds / "train"), "--episode", str(episode), "--save", str(out)]
        )
        assert result.exit_code == 0, result.output
        assert ("/phase/history_only" in _entities(out)) is shown
