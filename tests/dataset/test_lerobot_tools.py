"""LeRobot's own tools on a magvla dataset: docs/curation.md's lerobot-edit-dataset command, as written (the real
console script, in a process forked from tests/zygote.py), deletes an episode in place; the result reloads in
LeRobot, and magvla trains on it. The docs test leaves that command to this test (tests/test_docs.py,
``EDIT_TOOLS``)."""

from __future__ import annotations

import math
import os
import shlex
import shutil
import sys
from pathlib import Path

import pytest

from tests import zygote

BIN = Path(sys.executable).parent
DOC = Path(__file__).resolve().parents[2] / "docs" / "curation.md"


def documented_edit() -> list[str]:
    """The arguments of docs/curation.md's lerobot-edit-dataset command (shown once), as the docs test reads them."""
    from tests.test_docs import documented_commands

    shown = [shlex.split(c)[1:] for _, c in documented_commands(docs=[DOC]) if "/lerobot-edit-dataset " in c]
    assert len(shown) == 1, f"docs/curation.md shows lerobot-edit-dataset {len(shown)} times"
    return shown[0]


@pytest.mark.slow
def test_lerobot_edit_dataset_deletes_an_episode_and_magvla_trains_on_the_result(sim_ds: Path, tmp_path: Path) -> None:
    from dataclasses import replace

    from magvla_data.dataset.build import load_split
    from magvla_model.presets import get_preset
    from magvla_model.train import train

    args = documented_edit()
    assert args[args.index("--operation.episode_indices") + 1] == "[0]"
    ds = Path(shutil.copytree(sim_ds, tmp_path / "CDS", ignore=shutil.ignore_patterns(".magvla_cache")))
    before = load_split(ds, "train")
    assert before.meta.total_episodes == 2
    kept_frames = before.meta.total_frames - int(before.meta.episodes[0]["length"])
    env = {**os.environ, "HF_LEROBOT_HOME": str(tmp_path / "home")}  # offline, tests/conftest.py
    done = zygote.run(
        [str(BIN / "lerobot-edit-dataset"), *args], cwd=tmp_path, capture_output=True, text=True, env=env, timeout=300
    )
    from tests.test_docs import _arrow_exit_abort

    assert done.returncode == 0 or _arrow_exit_abort(done), done.stderr[-3000:]
    after = load_split(ds, "train")  # reloads with LeRobot: one episode, renumbered from 0
    assert after.meta.total_episodes == 1 and after.meta.total_frames == kept_frames
    assert (ds / "train_old").is_dir()  # LeRobot keeps the original beside it (--new_root is --root: in place)
    assert not (tmp_path / "home").exists()  # nothing written to LeRobot's home
    preset = get_preset("cpu-tiny")
    cfg = replace(preset.train, steps=2, batch_size=4, micro_batch=4, eval_every=2, save_every=2, val_samples=8)
    result, _ = train(ds, tmp_path / "CRUN", preset.policy, cfg, preset="cpu-tiny")
    assert result.steps == 2 and math.isfinite(result.final_train_loss)
