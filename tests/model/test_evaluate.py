"""Offline evaluation of a run (evaluate.py): the metrics overall and per task, column names, refusals."""

import json
from pathlib import Path

import pytest

from magvla_model.evaluate import EvaluateError, evaluate_run, run_names


def test_a_run_is_evaluated_overall_and_per_task(tiny_run: Path) -> None:
    dataset = Path(json.loads((tiny_run / "config.json").read_text())["dataset"])
    seen: list[int] = []
    metrics = evaluate_run(tiny_run, dataset / "val", on_start=seen.append, on_batch=seen.append)
    assert seen[0] == metrics["samples"] and sum(seen[1:]) == metrics["samples"]  # every sample predicted once
    assert metrics["head"] == "act" and metrics["run"] == str(tiny_run)
    assert set(metrics["per_task"]) <= {"A", "B", "C"} and metrics["per_task"]
    assert sum(m["samples"] for m in metrics["per_task"].values()) == metrics["samples"]


def test_names_default_to_folders_and_repeat_as_paths() -> None:
    assert run_names([Path("x/RUN_act"), Path("y/RUN_mlp")]) == ["RUN_act", "RUN_mlp"]
    assert run_names([Path("x/RUN"), Path("y/RUN")]) == ["x/RUN", "y/RUN"]
    assert run_names([Path("a"), Path("b")], ["ACT", "MLP"]) == ["ACT", "MLP"]
    with pytest.raises(EvaluateError, match="--name given 1 times for 2 runs"):
        run_names([Path("a"), Path("b")], ["ACT"])


def test_not_a_split_or_not_a_run_is_named(tiny_run: Path, tmp_path: Path) -> None:
    with pytest.raises(EvaluateError, match="not a dataset split"):
        evaluate_run(tiny_run, tmp_path)
    split = tmp_path / "test"
    (split / "meta").mkdir(parents=True)
    (split / "meta" / "info.json").write_text("{}")
    with pytest.raises(EvaluateError, match="not a training run or a saved policy"):
        evaluate_run(tmp_path / "nothing", split)
