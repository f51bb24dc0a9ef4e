"""The GPU benchmarks run end to end at a toy size on the CPU (so benchmarks/gpu.sh is ready when a GPU is lent),
without the dataset stack the GPU image lacks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCKER = """
import importlib.abc, runpy, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in {"mcap", "foxglove", "lerobot", "av", "rerun", "datasets", "typer"}:
            raise ImportError("not on the GPU image: " + name)
sys.meta_path.insert(0, Block())
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def _run(script: str, *args: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", BLOCKER, str(ROOT / "benchmarks" / script), *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout)


def test_control_step_and_train_step_benchmarks_run_without_the_dataset_stack() -> None:
    step = _run("inference.py", "--config", "tiny", "--steps", "4", "--json")
    assert step["cached_ms_median"] > 0 and step["uncached_ms_median"] > 0 and step["image_size"] == 56
    train = _run("train_step.py", "--config", "tiny", "--batch", "4", "--micro-batch", "2", "--steps", "1", "--json")
    assert train["accumulation"] == 2 and train["data"] == "synthetic" and train["step_s_median"] > 0
    assert 0 < train["trainable_m"] < train["params_m"]  # LoRA: the language model itself stays frozen


def test_the_image_free_direction_baselines_score_a_split(sim_ds: Path) -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from direction_baselines import baselines
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    scores = baselines(sim_ds / "val")
    assert scores["zero"]["direction_accuracy"] == 0.0 and scores["zero"]["moving_steps"] > 0
    assert 0.5 < scores["last step"]["direction_accuracy"] <= 1.0  # the recorded arms move smoothly
    assert (
        scores["smoothed truth"]["rmse_overall"] < scores["last step"]["rmse_overall"] < scores["zero"]["rmse_overall"]
    )
