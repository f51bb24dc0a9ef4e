"""Training: presets, exact resume, 2-process DDP (gloo), metrics / plots / checkpoints in the run folder."""

import json
import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from magvla_model.presets import PRESETS, PresetError, TrainConfig, get_preset
from magvla_model.train import TrainError, keyframe_probabilities, step_rows, train
from tests import zygote

ROOT = Path(__file__).resolve().parents[2]


def _cfg(steps: int = 4):
    preset = get_preset("cpu-tiny")
    return preset.policy, replace(
        preset.train, steps=steps, batch_size=4, micro_batch=2, eval_every=2, save_every=2, val_samples=8, log_every=1
    )


def _trainable(policy) -> dict[str, torch.Tensor]:
    return {n: p.detach().clone() for n, p in policy.named_parameters() if p.requires_grad}


def test_presets_and_a_typo() -> None:
    assert {"magvla-7b", "magvla-3b", "gemma3-4b", "minicpm-v", "cpu"} <= set(PRESETS)
    paper = get_preset("magvla-7b")
    assert paper.policy.backbone.name == "qwen2.5-vl-7b" and paper.policy.backbone.image_size == 448
    assert paper.policy.backbone.bf16 and paper.policy.head.kind == "act" and paper.policy.head.chunk == 5
    lora = paper.policy.backbone.lora
    assert lora is not None and (lora.r, lora.alpha, lora.dropout) == (16, 32, 0.1)
    t = paper.train
    assert (t.steps, t.batch_size, t.weight_decay) == (5000, 64, 0.01)
    assert t.augment is not None and t.augment.brightness == (0.85, 1.15) and t.augment.contrast_p == 0.3
    with pytest.raises(PresetError, match="did you mean magvla-7b"):
        get_preset("magvla-7")


def test_step_draws_do_not_depend_on_the_process_count() -> None:
    a = step_rows(0, 7, 100, 8)
    np.testing.assert_array_equal(a, step_rows(0, 7, 100, 8))
    assert len(set(a.tolist())) == 8
    assert not np.array_equal(a, step_rows(0, 8, 100, 8))


def test_the_keyframe_weight_draws_high_copycat_error_samples_more_often() -> None:
    e = np.array([0.0, 0.1, 0.2, 0.3, 2.0] * 40)  # one sample in five is a keyframe
    assert keyframe_probabilities(e, 0.0) is None  # uniform: the draw is the old one, bit for bit
    np.testing.assert_array_equal(step_rows(3, 5, 200, 16, None), step_rows(3, 5, 200, 16))
    p = keyframe_probabilities(e, 1.0)
    assert p is not None and p.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(p[4] / p[1], 20.0)  # in proportion to e ...
    assert p[0] > 0  # ... but nothing is never drawn
    half = keyframe_probabilities(e, 0.5)
    m = e.mean()
    assert half is not None and half[4] / half[1] == pytest.approx((0.5 + 0.5 * 2.0 / m) / (0.5 + 0.5 * 0.1 / m))
    drawn = np.concatenate([step_rows(0, s, len(e), 16, p) for s in range(200)])
    assert np.mean(drawn % 5 == 4) > 0.6  # keyframes: 20 % of the samples, 2.0 / 2.6 of the weight
    assert np.mean(np.concatenate([step_rows(0, s, len(e), 16) for s in range(200)]) % 5 == 4) < 0.3
    for s in range(5):
        rows = step_rows(0, s, len(e), 16, p)
        assert len(set(rows.tolist())) == 16  # still without replacement
        np.testing.assert_array_equal(rows, step_rows(0, s, len(e), 16, p))  # and seeded
    with pytest.raises(ValueError, match="keyframe_weight must be in"):
        TrainConfig(keyframe_weight=1.5)


def test_a_resumed_run_matches_an_uninterrupted_one(sim_ds: Path, tmp_path: Path) -> None:
    policy_cfg, cfg = _cfg(4)
    _, full = train(sim_ds, tmp_path / "full", policy_cfg, cfg)
    _, first = train(sim_ds, tmp_path / "cut", policy_cfg, replace(cfg, steps=2))
    # "stop": only the checkpoint at step 2 remains; then resume to step 4
    result, resumed = train(sim_ds, tmp_path / "cut", policy_cfg, cfg, resume=True)
    assert result.resumed_from == 2
    a, b = _trainable(full), _trainable(resumed)
    assert a.keys() == b.keys()
    for name in a:
        torch.testing.assert_close(a[name], b[name], rtol=0, atol=1e-6, msg=name)
    assert any(not torch.equal(v, _trainable(first)[k]) for k, v in b.items())  # training moved the weights
    steps = [json.loads(x)["step"] for x in (tmp_path / "cut" / "metrics.jsonl").read_text().splitlines()]
    full_steps = [json.loads(x)["step"] for x in (tmp_path / "full" / "metrics.jsonl").read_text().splitlines()]
    assert steps == full_steps


def test_run_folder_has_config_metrics_plot_checkpoints_and_policy(tiny_run: Path) -> None:
    config = json.loads((tiny_run / "config.json").read_text())
    assert config["preset"] == "cpu-tiny" and config["train"]["steps"] == 6
    records = [json.loads(x) for x in (tiny_run / "metrics.jsonl").read_text().splitlines()]
    val = [r for r in records if r["split"] == "val"]
    assert [r["step"] for r in val] == [3, 6]
    assert {"rmse_overall", "direction_accuracy", "phase_accuracy_overall"} <= set(val[-1])
    assert (tiny_run / "loss.png").read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in (tiny_run / "checkpoints").iterdir()) == ["step-000003", "step-000006"]
    assert (tiny_run / "policy" / "config.json").is_file()
    stats = json.loads((tiny_run / "policy" / "stats.json").read_text())
    from magvla_model.data import SplitData

    train_split = SplitData(Path(config["dataset"]) / "train", 56)
    np.testing.assert_allclose(stats["action_mean"], train_split.action.mean(0), rtol=1e-5)  # train split only


def test_an_existing_run_is_not_overwritten_or_resumed_with_another_policy(tiny_run: Path) -> None:
    policy_cfg, cfg = _cfg(2)
    config = json.loads((tiny_run / "config.json").read_text())
    with pytest.raises(TrainError, match="already exists"):
        train(Path(config["dataset"]), tiny_run, policy_cfg, cfg)
    other = replace(policy_cfg, head=replace(policy_cfg.head, kind="mlp"))
    with pytest.raises(TrainError, match="another policy configuration"):
        train(Path(config["dataset"]), tiny_run, other, cfg, resume=True)


@pytest.mark.slow
def test_two_processes_hold_identical_weights_after_steps(sim_ds: Path, tmp_path: Path) -> None:
    worker = ROOT / "tests" / "model" / "ddp_worker.py"
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node=2",
        str(worker),
        str(sim_ds),
        str(tmp_path / "RUN"),
    ]
    # the launcher forked from the zygote (tests/zygote.py); the two workers it starts are fresh interpreters
    done = zygote.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    r0, r1 = (load_file(str(tmp_path / f"rank{r}.safetensors")) for r in (0, 1))
    assert r0.keys() == r1.keys() and len(r0) > 10
    for name in r0:
        assert torch.equal(r0[name], r1[name]), name
    init = load_file(str(tmp_path / "init.safetensors"))
    assert any(not torch.equal(init[k], r0[k]) for k in r0)
    summary = json.loads((tmp_path / "RUN" / "train_summary.json").read_text())
    assert summary["processes"] == 2 and summary["accumulation"] == 2


def test_validation_encodes_each_frame_once_and_reports_the_policys_loss(sim_ds: Path) -> None:
    from magvla_model.data import SplitData
    from magvla_model.evaluate import predict_split
    from magvla_model.policy import MagVLAPolicy, NormStats

    preset = get_preset("cpu-tiny")
    data = SplitData.for_policy(sim_ds / "val", preset.policy)
    torch.manual_seed(0)
    policy = MagVLAPolicy(preset.policy, NormStats(**data.stats())).eval()
    rows = np.arange(0, 24)
    encoded: list[int] = []
    encode = policy.backbone.encode_frames
    policy.backbone.encode_frames = lambda frames: encoded.append(len(frames)) or encode(frames)  # type: ignore[method-assign]
    losses: list[float] = []
    with torch.no_grad():
        pred = predict_split(policy, data, rows, batch_size=8, losses=losses)
    distinct = {fid for r in rows for fid in data.batch(np.array([r]))["frame_ids"][0]}
    assert sum(encoded) == len(distinct)  # the loss pass reused the prediction's features
    assert len(losses) == 3 and len(pred.rows) == 24
    with torch.no_grad():  # the same loss as the plain forward pass on decoded frames
        direct = [float(policy(data.batch(rows[i : i + 8]))["loss"]) for i in range(0, 24, 8)]
    np.testing.assert_allclose(losses, direct, rtol=1e-4)


def test_history_only_rows_are_never_drawn_and_never_predicted(
    history_ds: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from magvla_model.data import SplitData
    from magvla_model.evaluate import predict_split

    policy_cfg, cfg = _cfg(6)
    cfg = replace(cfg, batch_size=16, micro_batch=16, keyframe_weight=0.5)
    drawn: list[int] = []
    batch = SplitData.batch

    def recording(self: SplitData, rows: np.ndarray, *args: object, **kwargs: object) -> dict:
        if self.root.name == "train":
            drawn.extend(int(r) for r in rows)
        return batch(self, rows, *args, **kwargs)

    monkeypatch.setattr(SplitData, "batch", recording)
    _, policy = train(history_ds, tmp_path / "run", policy_cfg, cfg)
    data = SplitData.for_policy(history_ds / "train", policy_cfg)
    history = set(range(len(data))) - set(data.samples.tolist())
    assert len(drawn) == 6 * 16 and len(history) == 5 and not history & set(drawn)
    assert len(set(drawn)) > 40  # the draws cover the split's samples (88 rows), not a corner of them
    monkeypatch.setattr(SplitData, "batch", batch)
    pred = predict_split(policy, data, batch_size=32)  # evaluate and replay predict the samples only
    np.testing.assert_array_equal(pred.rows, data.samples)


@pytest.mark.slow
def test_kill_9_at_every_stage_then_resume_ends_as_an_uninterrupted_run(sim_ds: Path, tmp_path: Path) -> None:
    """A real ``magvla train --resume`` killed (SIGKILL) at 15 exact moments: mid-checkpoint (each file, half
    written, before the rename), mid-validation, a log line cut short, during the final policy and the summary;
    resumed after each, it ends with the steps, metrics, summary and weights of a run never interrupted."""
    from magvla_model.policy import MagVLAPolicy

    args = ["--preset", "cpu-tiny", "--steps", "6", "--batch-size", "4", "--micro-batch", "2"]
    args += ["--eval-every", "3", "--save-every", "1"]
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    helper = ROOT / "tests" / "model" / "_kill_train.py"
    full, cut = tmp_path / "full", tmp_path / "cut"
    done = zygote.run(  # forked from the zygote that has imported torch and transformers (tests/zygote.py)
        [sys.executable, str(helper), str(sim_ds), str(full), str(cut), json.dumps(args)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout.splitlines()[-1])
    assert report["reference"] == 0 and report["final"] == 0, report
    assert len(report["attempts"]) >= 10 and all(code == -9 for _, code in report["attempts"]), report
    a, b = MagVLAPolicy.from_pretrained(full / "policy"), MagVLAPolicy.from_pretrained(cut / "policy")
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for name in sa:
        torch.testing.assert_close(sa[name], sb[name], rtol=0, atol=1e-6, msg=name)

    def steps(run: Path) -> list[tuple[int, str]]:
        return [(r["step"], r["split"]) for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines())]

    assert steps(cut) == steps(full)
    summary_cut, summary_full = (json.loads((r / "train_summary.json").read_text()) for r in (cut, full))
    assert summary_cut["steps"] == summary_full["steps"] == 6
    assert summary_cut["val"] == pytest.approx(summary_full["val"])
    assert summary_cut["final_train_loss"] == pytest.approx(summary_full["final_train_loss"])
    assert sorted(p.name for p in (cut / "checkpoints").iterdir()) == [f"step-00000{k}" for k in range(1, 7)]
    assert not list(cut.glob(".*"))  # no temporary left in the run folder
