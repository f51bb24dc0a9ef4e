"""The phase labeller (labels/labeller.py): against the simulator's ground truth, confidence, repeatability."""

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest

from magvla_data.labels.labeller import LabelerConfig, label_episode, label_file
from magvla_data.labels.sidecar import read_sidecar, sidecar_path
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


def test_labelling_never_touches_the_recording_and_is_repeatable(sim_raw: Path, tmp_path: Path) -> None:
    path = _episodes(Path(shutil.copytree(sim_raw, tmp_path / "RAW")))[0]  # writes a sidecar: on a copy
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    first = sidecar_path(path).read_text()
    label_file(path)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    assert sidecar_path(path).read_text() == first
    assert not list(path.parent.glob(".*.tmp"))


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


def test_the_cargo_still_while_the_arms_drive_after_the_switch_is_timed() -> None:
    from magvla_data.labels.labeller import _still_while_driving_s

    frame_s = np.arange(0, 4, 1 / 30)
    x = np.where(frame_s < 2.0, 100.0 * frame_s, 200.0)  # pushed at 100 um/s, then still from 2 s
    cargo_um = np.stack([x, np.zeros_like(x)], axis=1)
    switch = int(np.searchsorted(frame_s, 1.0))
    driving = np.full_like(frame_s, 500.0)
    # still from 2.2 s (the speed is taken over 0.2 s) to the window's end, 1 + push_check_s (2 s) = 3 s
    assert _still_while_driving_s(frame_s, cargo_um, driving, switch, LabelerConfig()) == pytest.approx(0.8, abs=0.04)
    resting = np.where(frame_s < 2.0, 500.0, 0.0)  # the arms stopped too (a reclutch): nothing wrong
    assert _still_while_driving_s(frame_s, cargo_um, resting, switch, LabelerConfig()) == 0.0
