"""What a build writes beside the splits (dataset/card.py), from collected episodes, without LeRobot."""

import json
from pathlib import Path

from magvla_data.dataset.card import write_side_files
from magvla_data.dataset.collect import collect
from magvla_data.dataset.config import BuildConfig
from magvla_data.record.session import Session
from tests.synthetic import regular, write_episode


def test_the_card_split_file_and_units_describe_the_plan(tmp_path: Path) -> None:
    session = Session.open(tmp_path / "raw")
    for i, seconds in enumerate((1.5, 2.0, 2.5, 1.5)):
        write_episode(session, "ABCA"[i], regular(seconds))
    config = BuildConfig(seed=3)
    sources, notes = collect([tmp_path / "raw"], config)
    plan = {"train": [(sources[0], "push it"), (sources[3], "push it again")], "val": [(sources[1], "v")]}
    plan["test"] = [(sources[2], "t")]
    root = tmp_path / "DS"
    for split in plan:
        (root / split / "meta").mkdir(parents=True)
    summary = write_side_files(root, plan, config, notes, [], [{"episode": "x", "reason": "r"}], (960, 1280, 3))
    on_disk = json.loads((root / "split.json").read_text())
    assert on_disk["summary"] == json.loads(json.dumps(summary))
    assert summary["episodes"] == {"train": 2, "val": 1, "test": 1} and summary["seed"] == 3
    assert summary["tasks"]["train"] == {"A": 2} and summary["left_out"] == [{"episode": "x", "reason": "r"}]
    frames = {s: sum(len(src.data.phase) for src, _ in eps) for s, eps in plan.items()}
    assert summary["frames"] == frames
    entry = on_disk["episodes"][sources[3].key]
    assert entry["split"] == "train" and entry["episode_index"] == 1 and entry["prompt"] == "push it again"
    assert entry["content_hash"] == sources[3].content_hash and entry["intervention"] is False
    for split in plan:
        meta = json.loads((root / split / "meta" / "magvla.json").read_text())
        assert meta["split"] == split and meta["units"]["position_unit"] == "tick"
    card = (root / "README.md").read_text()
    assert "| train | 2 |" in card and "push it again" in card
