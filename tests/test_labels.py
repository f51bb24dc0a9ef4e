import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from magvla_data.labels import (
    LabelerConfig,
    apply_override,
    label_episode,
    label_file,
    override_path,
    read_sidecar,
    sidecar_path,
)
from magvla_data.record.reader import read_episode
from magvla_data.record.session import Session
from tests.synthetic import regular, write_episode


def _episodes(root: Path) -> list[Path]:
    session = Session.open(root)
    return [session.path_of(e) for e in session.episodes]


def test_labels_match_the_simulator_ground_truth(sim_raw: Path) -> None:
    for path in _episodes(sim_raw):
        labels = read_sidecar(path)
        gt = labels["ground_truth"]
        assert gt["frame_accuracy"] >= 0.98, (path.name, gt)
        if gt["switch_time_s"] is not None:
            assert gt["switch_time_error_s"] <= 0.3, (path.name, gt)
        assert labels["labels"] == sorted(labels["labels"])  # approach, then transport
        assert len(labels["labels"]) == len(read_episode(path, with_frames=False).frames)


def test_labelling_never_touches_the_recording_and_is_repeatable(sim_raw: Path) -> None:
    path = _episodes(sim_raw)[0]
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    first = sidecar_path(path).read_text()
    label_file(path)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    assert sidecar_path(path).read_text() == first
    assert not list(path.parent.glob(".*.tmp"))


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


def test_override_file_next_to_the_episode_is_applied(sim_raw: Path) -> None:
    path = _episodes(sim_raw)[2]
    override_path(path).write_text(json.dumps({"ranges": [[0, -1, 0]]}))
    try:
        labels = label_file(path)
        assert set(labels.labels) == {0} and labels.source == "auto+override"
    finally:
        override_path(path).unlink()
        label_file(path)


def test_no_cargo_in_view_is_low_confidence(tmp_path: Path) -> None:
    session = Session.open(tmp_path / "raw")
    path = write_episode(session, "A", regular(2.0), with_labels=False)  # uniform grey frames
    labels = label_episode(read_episode(path))
    assert labels.low_confidence and labels.cues["cargo_found"] is False
    assert labels.switch_frame is None and set(labels.labels) == {0}


def test_labeler_config_validates() -> None:
    with pytest.raises(ValueError, match="onset_um"):
        LabelerConfig(onset_um=50.0, move_um=40.0)
    assert np.isclose(LabelerConfig().move_um, 40.0)


def test_confident_on_clean_sim_episodes_and_not_after_a_track_jump(sim_raw: Path) -> None:
    episode = read_episode(_episodes(sim_raw)[1])
    clean = label_episode(episode)
    assert clean.confidence > 0.9 and not clean.low_confidence
    jumpy = label_episode(episode, LabelerConfig(max_step_um=1.0))  # every real motion now looks like a jump
    assert jumpy.low_confidence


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


def test_an_override_that_is_a_directory_is_refused(sim_raw: Path) -> None:
    path = _episodes(sim_raw)[0]
    override_path(path).mkdir()
    try:
        with pytest.raises(ValueError, match="not a file"):
            label_file(path)
    finally:
        override_path(path).rmdir()


def test_an_override_moves_the_switch_time_too(sim_raw: Path) -> None:
    path = _episodes(sim_raw)[1]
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
