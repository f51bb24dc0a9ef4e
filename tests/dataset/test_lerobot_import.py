"""``magvla import-lerobot``: LeRobot datasets of magvla's robots (made here with LeRobot's own writer, small frames)
as raw sessions; what it refuses, in one line. LeRobot's dagger end to end: tests/plugins/test_lerobot_dagger.py."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from magvla_data.contract import ROBOT_ACTION_NAMES, ROBOT_STATE_NAMES
from magvla_data.dataset.lerobot_import import Run, runs
from magvla_data.record.reader import read_episode
from magvla_data.record.session import Session

H, W = 48, 64


def _state(k: int) -> np.ndarray:
    return np.array([1000 + 7.0 * k, 2000 - 3.0 * k, 3000 + 1.0 * k, 4000 + 0.5 * k])


def make_dataset(
    root: Path, episodes: list[list[bool]], robot_type: str = "magvla_sim", action: str = "position", fps: int = 10,
    state_names: list[str] = ROBOT_STATE_NAMES, intervention: bool = True,
) -> Path:  # fmt: skip
    """A LeRobot dataset written by LeRobot (images, not videos): one episode per list of intervention flags; the
    state of frame k is ``_state(k)``, each frame's pixels ``k`` (so a frame says which it is)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    names = ROBOT_STATE_NAMES if action == "position" else ROBOT_ACTION_NAMES
    features = {
        "observation.state": {"dtype": "float32", "shape": (4,), "names": state_names},
        "action": {"dtype": "float32", "shape": (4,), "names": names},
        "observation.images.microscope": {"dtype": "image", "shape": (H, W, 3), "names": ["height", "width", "rgb"]},
    }
    if intervention:
        features["intervention"] = {"dtype": "bool", "shape": (1,), "names": None}
    ds = LeRobotDataset.create("local/rollout_test", fps, root=root, robot_type=robot_type, features=features,
                               use_videos=False)  # fmt: skip
    k = 0
    for flags in episodes:
        for flag in flags:
            delta = np.array([7.0, -3.0, 1.0, 0.5])
            frame = {
                "observation.state": _state(k).astype(np.float32),
                "action": (_state(k) + delta if action == "position" else delta).astype(np.float32),
                "observation.images.microscope": np.full((H, W, 3), k % 256, dtype=np.uint8),
                "task": "push the cargo into the goal",
            }
            if intervention:
                frame["intervention"] = np.array([flag])
            ds.add_frame(frame)
            k += 1
        ds.save_episode()
    ds.finalize()
    return root


def test_runs_are_the_episodes_or_their_intervention_runs() -> None:
    episode = np.array([0] * 8 + [1] * 5)
    flags = np.array([0, 1, 1, 0, 1, 1, 1, 1, 1, 1, 0, 0, 1], dtype=bool)
    assert runs(episode, flags, all_frames=False) == [
        Run(0, 1, 2, True), Run(0, 4, 7, True), Run(1, 8, 9, True), Run(1, 12, 12, True)  # a run ends with its episode
    ]  # fmt: skip
    assert runs(episode, flags, all_frames=True) == [Run(0, 0, 7, True), Run(1, 8, 12, True)]
    assert runs(episode, None, all_frames=False) == [Run(0, 0, 7, False), Run(1, 8, 12, False)]


def test_corrections_become_intervention_episodes_frame_for_frame(tmp_path: Path, capsys) -> None:
    """Each run of intervention frames an intervention episode (a short one skipped and listed); the states, the
    targets (the action, ticks) and the frames are LeRobot's, at its timestamps."""
    root = make_dataset(tmp_path / "LR", [[False] * 3 + [True] * 12 + [False] * 2 + [True] * 4, [True] * 11])
    assert main(["import-lerobot", str(root), "--out", str(tmp_path / "RAW2"), "--task", "C", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [(e["lerobot_episode"], e["rows"], e["frames"]) for e in summary["episodes"]] == [
        (0, [3, 14], 12), (1, [21, 31], 11)
    ]  # fmt: skip
    assert [(s["rows"], s["why"]) for s in summary["skipped"]] == [([17, 20], "4 frames < 10")]
    session = Session.open(tmp_path / "RAW2")
    assert [e.status for e in session.episodes] == ["complete", "complete"] and session.backend == "sim"
    episode = read_episode(session.path_of(session.episodes[0]))
    assert episode.meta["intervention"] and episode.meta["task"] == "C" and episode.meta["camera_fps"] == 10
    assert episode.meta["imported_from"]["rows"] == [3, 14] and episode.meta["operator"] == "lerobot"
    assert episode.meta["imported_from"]["task"] == "push the cargo into the goal"
    assert episode.meta["backend"] == "sim-realtime" and episode.meta["rig_config"]["task"] == "C"
    assert [round((f.host_ns - episode.frames[0].host_ns) / 1e8) for f in episode.frames] == list(range(12))
    right = np.array([r["position_ticks"][:2] for r in episode.topics["/manipulator/right"]])
    np.testing.assert_allclose(right, [_state(k)[2:] for k in range(3, 15)])
    targets = np.array([c["target_ticks"] for c in episode.topics["/command/left"]])
    np.testing.assert_allclose(targets, [_state(k)[:2] + [7.0, -3.0] for k in range(3, 15)], atol=1e-3)
    assert [int(f.decode().mean().round()) for f in episode.frames] == list(range(3, 15))
    assert not episode.problems()


def test_a_dataset_of_deltas_imports_whole_episodes(tmp_path: Path, capsys) -> None:
    """lerobot-record's datasets (delta actions, no intervention column): each episode whole, its targets the state
    plus the delta; --all-frames does the same for a dagger dataset."""
    root = make_dataset(tmp_path / "LR", [[False] * 10, [False] * 12], action="delta", intervention=False)
    assert main(["import-lerobot", str(root), "--out", str(tmp_path / "RAW"), "--task", "A", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [(e["frames"], e["intervention"]) for e in summary["episodes"]] == [(10, False), (12, False)]
    session = Session.open(tmp_path / "RAW")
    episode = read_episode(session.path_of(session.episodes[1]))
    assert not episode.meta.get("intervention")
    targets = np.array([c["target_ticks"] for c in episode.topics["/command/right"]])
    np.testing.assert_allclose(targets, [_state(k)[2:] + [1.0, 0.5] for k in range(10, 22)], atol=1e-3)
    dagger = make_dataset(tmp_path / "DAG", [[False] * 5 + [True] * 6])
    assert main(["import-lerobot", str(dagger), "--out", str(tmp_path / "ALL"), "--task", "A", "--all-frames"]) == 0
    [whole] = Session.open(tmp_path / "ALL").episodes
    assert whole.frames == 11
    # a dataset of the lab rig: a hardware session, with the rig config's scales
    rig = make_dataset(tmp_path / "RIG", [[True] * 10], robot_type="magvla_rig")
    example = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"
    assert (
        main(["import-lerobot", str(rig), "--out", str(tmp_path / "HW"), "--task", "B", "--rig-config", str(example)])
        == 0
    )
    hardware = Session.open(tmp_path / "HW")
    meta = read_episode(hardware.path_of(hardware.episodes[0])).meta
    assert hardware.backend == "hardware" and meta["backend"] == "hardware" and meta["intervention"]
    from magvla_data.rig.config import load_rig_config

    assert meta["um_per_tick"] == load_rig_config(example).um_per_tick


@pytest.mark.parametrize(
    ("case", "says"),
    [
        ("missing", "LR: no such folder"),
        ("not-a-dataset", "not a LeRobot dataset (no meta/info.json)"),
        ("broken-info", "not LeRobot dataset metadata"),
        ("features-a-list", "features is not LeRobot's map of feature name to its description"),
        ("escaping-paths", "info.json: data_path: '../elsewhere/0.parquet' leads outside"),
        ("another-robot", "observation.state is ['shoulder.pos'"),
        ("rig-without-config", "recorded on magvla_rig, not magvla_sim: give the lab rig's config (--rig-config"),
        ("slow", "recorded at 5 fps, below the 10 Hz of training"),
        ("hardware-session", "a hardware session; this dataset's episodes are sim"),
        ("bad-task", "task must be one of A, B, C, got 'D'"),
        ("no-task", "--task is needed: the task the dataset was recorded on (A, B, C)"),
    ],
)
def test_what_it_refuses_in_one_line(case: str, says: str, tmp_path: Path, capsys) -> None:
    root, task = tmp_path / "LR", "B"
    if case == "not-a-dataset":
        root.mkdir()
    elif case == "broken-info":
        (root / "meta").mkdir(parents=True)
        (root / "meta" / "info.json").write_text("{not json")
    elif case == "features-a-list":
        (root / "meta").mkdir(parents=True)
        (root / "meta" / "info.json").write_text(json.dumps({"features": ["action"], "fps": 10}))
    elif case == "escaping-paths":
        make_dataset(root, [[True] * 10])
        info = json.loads((root / "meta" / "info.json").read_text())
        info["data_path"] = "../elsewhere/{chunk_index}.parquet"
        (root / "meta" / "info.json").write_text(json.dumps(info))
    elif case == "another-robot":
        make_dataset(root, [[True] * 10], state_names=["shoulder.pos", "elbow.pos", "wrist.pos", "grip.pos"])
    elif case == "rig-without-config":
        make_dataset(root, [[True] * 10], robot_type="magvla_rig")
    elif case == "slow":
        make_dataset(root, [[True] * 10], fps=5)
    elif case == "hardware-session":
        make_dataset(root, [[True] * 10])
        Session.open(tmp_path / "RAW", backend="hardware")
    elif case in ("bad-task", "no-task"):
        make_dataset(root, [[True] * 10])
        task = "D" if case == "bad-task" else ""
    capsys.readouterr()  # what making the dataset printed
    task_args = ["--task", task] if task else []
    assert main(["import-lerobot", str(root), "--out", str(tmp_path / "RAW"), *task_args]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and says in lines[0], lines
    if case != "hardware-session":
        assert not (tmp_path / "RAW").exists()  # nothing written
