"""Video files by LeRobot's metadata (dataset/videos.py): the same file LeRobot itself names for each episode."""

import json
from pathlib import Path

import pandas as pd

from magvla_data.contract import IMAGE_KEY
from magvla_data.dataset.videos import video_file, video_span_s


def test_each_episode_names_the_file_lerobot_names(sim_ds: Path) -> None:
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    for split in ("train", "val", "test"):
        root = sim_ds / split
        info = json.loads((root / "meta" / "info.json").read_text())
        meta = LeRobotDatasetMetadata(f"magvla/{split}", root=root)
        episodes = pd.concat(pd.read_parquet(p) for p in sorted((root / "meta" / "episodes").rglob("*.parquet")))
        for _, row in episodes.iterrows():
            path = video_file(root, info, row)
            assert path == root / meta.get_video_file_path(int(row["episode_index"]), IMAGE_KEY) and path.is_file()
            start, end = video_span_s(row)
            assert 0 <= start < end


def test_another_layout_template_is_followed() -> None:
    info = {"video_path": "clips/{video_key}/{chunk_index}_{file_index}.mp4"}
    row = {f"videos/{IMAGE_KEY}/chunk_index": 2, f"videos/{IMAGE_KEY}/file_index": 7}
    assert video_file(Path("/ds/train"), info, row) == Path(f"/ds/train/clips/{IMAGE_KEY}/2_7.mp4")
