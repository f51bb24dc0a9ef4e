"""Training state as safetensors + JSON (training_state.py): exact round trips, nothing unpickled, damage named."""

import json
import pickle
from dataclasses import asdict
from pathlib import Path

import pytest
import torch

from magvla_model.run_dir import RunDir, TrainError
from magvla_model.training_state import (
    STRUCTURE,
    TENSORS,
    DamagedCheckpoint,
    load_training_state,
    save_training_state,
)
from tests.model.conftest import make_policy


def _stepped_optimizer() -> tuple[torch.nn.Module, torch.optim.Optimizer, torch.optim.lr_scheduler.LRScheduler]:
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Linear(4, 2))
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3, betas=(0.8, 0.95), weight_decay=0.01)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: 1.0 / (s + 1))
    for _ in range(3):
        model(torch.randn(5, 3)).pow(2).mean().backward()
        optimizer.step()
        scheduler.step()
        optimizer.zero_grad()
    return model, optimizer, scheduler


def _assert_same(a: object, b: object) -> None:
    assert type(a) is type(b), (a, b)
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b)
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, list | tuple):
        assert isinstance(b, list | tuple) and len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    else:
        assert a == b or (a != a and b != b), (a, b)  # nan == nan here


def test_optimizer_and_scheduler_state_come_back_exactly(tmp_path: Path) -> None:
    model, optimizer, scheduler = _stepped_optimizer()
    state = {
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "step": 3,
        "odd": {"nan": float("nan"), "inf": float("-inf"), "t": (1, "x", None), "$literal": True},
    }
    save_training_state(tmp_path, state)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([TENSORS, STRUCTURE])
    back = load_training_state(tmp_path)
    _assert_same(state, back)
    # and the optimiser continues exactly from it
    _, fresh, fresh_sched = _stepped_optimizer()
    fresh.load_state_dict(back["optimizer"])
    fresh_sched.load_state_dict(back["scheduler"])
    assert fresh.state_dict()["param_groups"] == optimizer.state_dict()["param_groups"]


def test_a_pickled_state_is_refused_without_running_it(tmp_path: Path) -> None:
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self) -> tuple:
            return (Path.write_text, (marker, "code from a run folder ran"))

    ckpt = tmp_path / "RUN" / "checkpoints" / "step-000002"
    ckpt.mkdir(parents=True)
    (ckpt / "training_state.pt").write_bytes(pickle.dumps({"step": 2, "x": Payload()}))
    with pytest.raises(DamagedCheckpoint, match=r"training_state\.pt: a pickled training state .* not loaded"):
        load_training_state(ckpt)
    policy = make_policy("mlp")
    with pytest.raises(TrainError, match=r"no whole checkpoint to resume from; .*training_state\.pt") as info:
        RunDir(tmp_path / "RUN").check_start(resume=True, policy_config=policy.config)
    assert "\n" not in str(info.value)
    assert not marker.exists()


def test_a_forged_structure_cannot_reach_anything_but_data(tmp_path: Path) -> None:
    save_training_state(tmp_path, {"step": 1, "w": torch.ones(2)})
    doc = json.loads((tmp_path / STRUCTURE).read_text())
    for bad in ({"$tensor": "99"}, {"$call": "os.system"}, {"$float": "__import__('os')"}, {"$dict": [[[1], 2]]}):
        doc["state"]["w"] = bad
        (tmp_path / STRUCTURE).write_text(json.dumps(doc))
        with pytest.raises(DamagedCheckpoint, match=r"training_state\.json: damaged state tree"):
            load_training_state(tmp_path)


@pytest.mark.parametrize(
    "damage",
    [
        lambda d: (d / TENSORS).write_bytes((d / TENSORS).read_bytes()[:-7]),
        lambda d: (d / TENSORS).write_bytes(b"\0" * 16 + (d / TENSORS).read_bytes()[16:]),
        lambda d: (d / STRUCTURE).write_text((d / STRUCTURE).read_text()[:40]),
        lambda d: (d / STRUCTURE).write_text('{"format": 99}'),
        lambda d: (d / TENSORS).unlink(),
        lambda d: (d / STRUCTURE).write_bytes(b"\xff\xfe"),
    ],
    ids=["cut-short", "bytes-changed", "json-cut", "other-format", "missing", "not-text"],
)
def test_damage_is_named_in_one_line(tmp_path: Path, damage) -> None:
    save_training_state(tmp_path, {"step": 1, "w": torch.arange(10.0)})
    damage(tmp_path)
    with pytest.raises(DamagedCheckpoint, match=r"training_state\.(json|safetensors)") as info:
        load_training_state(tmp_path)
    assert "\n" not in str(info.value)


def _run_with_checkpoints(root: Path, steps: tuple[int, ...]) -> RunDir:
    policy = make_policy("mlp")
    optimizer = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-3)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda _s: 1.0)
    run = RunDir(root)
    run.create({"policy": asdict(policy.config)}, None)
    for step in steps:
        run.log({"step": step, "split": "train", "loss": 1.0})
        run.checkpoint(step, policy, optimizer, scheduler)
    return run


def test_resume_takes_the_newest_whole_checkpoint_and_names_the_damaged_ones(tmp_path: Path) -> None:
    run = _run_with_checkpoints(tmp_path / "RUN", (1, 2, 3))
    ckpts = tmp_path / "RUN" / "checkpoints"
    # a kill while step 4 was written: its .partial folder holds a state file; it is never a candidate
    (ckpts / "step-000004.partial").mkdir()
    (ckpts / "step-000004.partial" / STRUCTURE).write_text("{")
    (ckpts / "step-000009.tmp").mkdir()
    config = make_policy("mlp").config
    assert run.check_start(resume=True, policy_config=config) == ckpts / "step-000003"
    assert run.damaged == []
    (ckpts / "step-000003" / TENSORS).write_bytes(b"garbage")
    assert run.check_start(resume=True, policy_config=config) == ckpts / "step-000002"
    assert len(run.damaged) == 1 and "step-000003" in run.damaged[0]
    assert run.load_state(ckpts / "step-000002")["step"] == 2
    for step in (1, 2):
        (ckpts / f"step-{step:06d}" / STRUCTURE).unlink()
    with pytest.raises(TrainError, match=r"RUN: no whole checkpoint to resume from; .*step-000003"):
        run.check_start(resume=True, policy_config=config)


def test_a_line_cut_short_in_metrics_is_dropped_on_resume(tmp_path: Path) -> None:
    run = _run_with_checkpoints(tmp_path / "RUN", (1, 2))
    with run.metrics_path.open("a") as f:
        f.write('{"step": 3, "split": "tr')  # killed mid-write
    run.create({}, resumed_at=2)
    assert [json.loads(x)["step"] for x in run.metrics_path.read_text().splitlines()] == [1, 2]
