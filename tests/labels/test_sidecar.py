"""Sidecars and overrides (labels/sidecar.py): precedence, bad overrides named, damaged sidecars named."""

import json
import shutil
from pathlib import Path

import pytest

from magvla_data.labels.labeller import label_episode, label_file
from magvla_data.labels.sidecar import apply_override, override_path, read_sidecar, sidecar_path
from magvla_data.record.reader import read_episode
from tests.labels.test_labeller import _episodes


def test_override_takes_precedence(sim_raw: Path, tmp_path: Path) -> None:
    episode = read_episode(_episodes(sim_raw)[1])
    labels = label_episode(episode)
    override = tmp_path / "o.json"
    override.write_text(json.dumps({"ranges": [[0, 99, 0], [100, -1, 1]]}))
    out = apply_override(labels, override)
    assert out.labels == [0] * 100 + [1] * (labels.frames - 100)
    assert out.source == "auto+override" and out.switch_frame == 100 and not out.low_confidence
    override.write_text(json.dumps({"ranges": [[0, 10**6, 1]]}))
    with pytest.raises(ValueError, match="o.json: bad override"):
        apply_override(label_episode(episode), override)


def _copy(sim_raw: Path, tmp_path: Path) -> Path:
    """A copy of the shared session, for the tests that write overrides beside its episodes."""
    return Path(shutil.copytree(sim_raw, tmp_path / "RAW"))


def test_override_file_next_to_the_episode_is_applied(sim_raw: Path, tmp_path: Path) -> None:
    path = _episodes(_copy(sim_raw, tmp_path))[2]
    override_path(path).write_text(json.dumps({"ranges": [[0, -1, 0]]}))
    try:
        labels = label_file(path)
        assert set(labels.labels) == {0} and labels.source == "auto+override"
    finally:
        override_path(path).unlink()
        label_file(path)


@pytest.mark.parametrize(
    ("ranges", "message"),
    [
        ([[100, -1, 1], [0, 99, 0]], "overlaps or comes before"),
        ([[0, 50, 1], [51, -1, 0]], "go back from transport to approach at frame 51"),
        ([[0, -1, True]], "is not three integers"),
        ([[0, 9.5, 1]], "is not three integers"),
        ([[0, 10, 2]], "phase must be 0"),
        ([], "non-empty list"),
    ],
)
def test_bad_overrides_are_refused_with_the_file_and_the_cause(
    sim_raw: Path, tmp_path: Path, ranges: list, message: str
) -> None:
    episode = read_episode(_episodes(sim_raw)[0])
    override = tmp_path / "o.json"
    override.write_text(json.dumps({"ranges": ranges}))
    with pytest.raises(ValueError, match=message) as info:
        apply_override(label_episode(episode), override)
    assert str(override) in str(info.value)


def test_an_override_that_is_a_directory_is_refused(sim_raw: Path, tmp_path: Path) -> None:
    path = _episodes(_copy(sim_raw, tmp_path))[0]
    override_path(path).mkdir()
    try:
        with pytest.raises(ValueError, match="not a file"):
            label_file(path)
    finally:
        override_path(path).rmdir()


def test_an_override_moves_the_switch_time_too(sim_raw: Path, tmp_path: Path) -> None:
    path = _episodes(_copy(sim_raw, tmp_path))[1]
    override_path(path).write_text(json.dumps({"ranges": [[0, 29, 0], [30, -1, 1]]}))
    try:
        labels = label_file(path)
    finally:
        override_path(path).unlink()
        label_file(path)
    episode = read_episode(path)  # once: read inside the comprehension it was read again for every frame (60 s)
    frame_s = [(f.host_ns - episode.meta["start_host_ns"]) / 1e9 for f in episode.frames]
    assert labels.switch_frame == 30 and labels.switch_time_s == pytest.approx(frame_s[30], abs=1e-4)


@pytest.mark.parametrize("content", ["{}", '{"labels": [0, 1, 2]}', '{"labels": [true, false]}', "[1]"])
def test_a_damaged_sidecar_is_named(tmp_path: Path, content: str) -> None:
    episode = tmp_path / "episode_000000.mcap"
    sidecar_path(episode).write_text(content)
    with pytest.raises(ValueError, match="labels.json: damaged labels"):
        read_sidecar(episode)
