"""LeRobot's own tools on a magvla dataset: lerobot-edit-dataset deletes an episode (the real console script, in a
subprocess), the result reloads in LeRobot, and magvla trains on it."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


@pytest.mark.slow
def test_lerobot_edit_dataset_deletes_an_episode_and_magvla_trains_on_the_result(sim_ds: Path, tmp_path: Path) -> None:
    from dataclasses import replace

    from magvla_data.dataset.build import load_split
    from magvla_model.presets import get_preset
    from magvla_model.train import train

    ds = Path(shutil.copytree(sim_ds, tmp_path / "DS", ignore=shutil.ignore_patterns(".magvla_cache")))
    before = load_split(ds, "train")
    assert before.meta.total_episodes == 2
    kept_frames = before.meta.total_frames - int(before.meta.episodes[0]["length"])
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(tmp_path / "home")}
    done = subprocess.run(
        [
            str(BIN / "lerobot-edit-dataset"),
            "--repo_id",
            "magvla/train",
            "--root",
            str(ds / "train"),
            "--new_root",
            str(ds / "train"),  # in place (LeRobot moves the original to train_old); else it writes to HF_LEROBOT_HOME
            "--operation.type",
            "delete_episodes",
            "--operation.episode_indices",
            "[0]",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    after = load_split(ds, "train")  # reloads with LeRobot: one episode, renumbered from 0
    assert after.meta.total_episodes == 1 and after.meta.total_frames == kept_frames
    assert (ds / "train_old").is_dir()  # LeRobot keeps the original beside it
    preset = get_preset("cpu-tiny")
    cfg = replace(preset.train, steps=2, batch_size=4, micro_batch=4, eval_every=2, save_every=2, val_samples=8)
    result, _ = train(ds, tmp_path / "RUN", preset.policy, cfg, preset="cpu-tiny")
    assert result.steps == 2 and math.isfinite(result.final_train_loss)
