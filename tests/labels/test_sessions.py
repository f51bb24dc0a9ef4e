"""Labelling whole sessions (labels/sessions.py): which episodes, the summary, what is skipped or refused."""

import shutil
import time
from pathlib import Path

import pytest

from magvla_data.labels.sessions import LabelSelectionError, label_sessions
from magvla_data.record.curation import decide
from magvla_data.record.session import Session


def test_a_session_is_labelled_with_its_summary_and_rejected_episodes_skipped(sim_raw: Path, tmp_path: Path) -> None:
    raw = tmp_path / "RAW"
    shutil.copytree(sim_raw, raw)
    durations = {e.index: e.duration_s for e in Session.open(raw).episodes}
    decide(raw, 3, "reject", episodes=durations, reason="cargo stuck", now=time.time)
    seen: list[int] = []
    summary = label_sessions([raw], on_start=seen.append, on_episode=lambda: seen.append(-1))
    assert seen == [3, -1, -1, -1]  # three to label, then one call per episode
    assert [e["episode"] for e in summary["episodes"]] == [f"RAW/episode_00000{i}" for i in range(3)]
    assert summary["skipped"] == [{"episode": "RAW/episode_000003", "reason": "rejected: cargo stuck"}]
    assert summary["damaged"] == [] and summary["frame_accuracy"] >= 0.98  # against the simulator's ground truth
    assert set(summary["frame_accuracy_per_task"]) == {"A", "B", "C"}
    assert all("labels" not in e for e in summary["episodes"])  # the per-frame list stays in the sidecar
    with pytest.raises(LabelSelectionError, match="episode 3 is rejected"):
        label_sessions([raw / "episode_000003.mcap"])


def test_a_folder_that_is_not_a_session_is_refused(tmp_path: Path) -> None:
    with pytest.raises(LabelSelectionError, match="not a recording session"):
        label_sessions([tmp_path])
