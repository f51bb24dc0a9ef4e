"""The run folder (run_dir.py): refusals, resume bookkeeping, whole checkpoints, the final policy, a callback."""

import json
from dataclasses import asdict
from pathlib import Path

import pytest
import torch

from magvla_model.run_dir import RunDir, TrainError
from tests.model.conftest import make_policy


def _optimizer(policy: torch.nn.Module) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.LRScheduler]:
    optimizer = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-3)
    return optimizer, torch.optim.lr_scheduler.LambdaLR(optimizer, lambda _step: 1.0)


def test_a_used_folder_is_refused_unless_resumed_with_the_same_policy(tmp_path: Path) -> None:
    policy = make_policy("act")
    run = RunDir(tmp_path / "RUN")
    assert run.check_start(resume=False, policy_config=policy.config) is None  # not there yet: a new run
    run.create({"preset": "cpu-tiny"}, None)
    with pytest.raises(TrainError, match=r"RUN: already exists and is not empty"):
        run.check_start(resume=False, policy_config=policy.config)
    assert run.check_start(resume=True, policy_config=policy.config) is None  # nothing saved yet: starts over


def test_a_checkpoint_is_whole_and_resume_drops_the_later_log(tmp_path: Path) -> None:
    policy = make_policy("mlp")
    optimizer, scheduler = _optimizer(policy)
    run = RunDir(tmp_path / "RUN")
    run.create({"policy": asdict(policy.config)}, None)
    for step in (1, 2, 3, 4):
        run.log({"step": step, "split": "train", "loss": 1.0 / step})
    run.checkpoint(2, policy, optimizer, scheduler)
    ckpt = run.latest_checkpoint()
    assert ckpt is not None and ckpt.name == "step-000002" and not list(ckpt.parent.glob("*.partial"))
    assert (ckpt / "policy" / "config.json").is_file() and (tmp_path / "RUN" / "loss.png").is_file()
    state = run.load_state(ckpt)
    trainable = {n for n, p in policy.named_parameters() if p.requires_grad}
    assert state["step"] == 2 and set(state["trainable"]) == trainable  # the frozen backbone is not copied
    assert run.check_start(resume=True, policy_config=policy.config) == ckpt
    other = make_policy("act")
    with pytest.raises(TrainError, match="another policy configuration"):
        run.check_start(resume=True, policy_config=other.config)
    run.create({"policy": asdict(policy.config)}, resumed_at=2)  # resume: steps 3 and 4 are logged again
    assert [json.loads(line)["step"] for line in run.metrics_path.read_text().splitlines()] == [1, 2]


def test_only_the_main_process_writes(tmp_path: Path) -> None:
    policy = make_policy("mlp")
    optimizer, scheduler = _optimizer(policy)
    run = RunDir(tmp_path / "RUN", main=False)
    run.create({}, None)
    run.log({"step": 1, "split": "train", "loss": 1.0})
    run.checkpoint(1, policy, optimizer, scheduler)
    run.finish(policy, {"steps": 1})
    assert not (tmp_path / "RUN").exists()
    main = RunDir(tmp_path / "RUN")
    main.create({}, None)
    main.finish(policy, {"steps": 1})
    assert json.loads((tmp_path / "RUN" / "train_summary.json").read_text()) == {"steps": 1}
    assert (tmp_path / "RUN" / "policy" / "config.json").is_file()
