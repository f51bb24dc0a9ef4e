"""The code a lab runs with downloaded weights (``--preset <hub preset> --model-id DIR``), on tiny checkpoints in
the standard Hugging Face layout: train, evaluate, replay and roll out; other base weights are refused."""

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from magvla_model.backbones.checkpoints import FAMILIES, PRESET_OF, write_tiny_checkpoint
from tests.synthetic import train_argv

runner = CliRunner()


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("hub")
    return {family: write_tiny_checkpoint(family, root / family) for family in FAMILIES}


def test_plain_transformers_loads_the_tiny_checkpoints(checkpoints: dict[str, Path]) -> None:
    from transformers import AutoModelForImageTextToText, AutoProcessor

    for family, folder in checkpoints.items():
        model = AutoModelForImageTextToText.from_pretrained(folder)
        processor = AutoProcessor.from_pretrained(folder)
        assert model.config.model_type.startswith(family.split("-")[0].replace(".", "_")[:4]), family
        assert processor.tokenizer is not None and processor.image_processor is not None


@pytest.mark.slow
@pytest.mark.parametrize("family", FAMILIES)
def test_train_evaluate_replay_rollout_through_the_hub_path(
    family: str, checkpoints: dict[str, Path], docs_ds: Path, tmp_path: Path
) -> None:
    run = tmp_path / "RUN"
    options = ["--model-id", str(checkpoints[family]), "--steps", "2", "--batch-size", "2", "--image-size", "112"]
    result = runner.invoke(app, train_argv(docs_ds, run, PRESET_OF[family], *options, "--json"))
    assert result.exit_code == 0, result.output
    config = json.loads((run / "config.json").read_text())
    assert config["preset"] == PRESET_OF[family] and config["policy"]["backbone"]["model_id"] == str(
        checkpoints[family]
    )
    assert not config["policy"]["backbone"]["name"].endswith("-tiny")  # the preset's hub backbone, not a tiny one
    base = json.loads((run / "policy" / "base.json").read_text())
    assert base["model_id"] == str(checkpoints[family]) and len(base["fingerprint"]) == 32
    assert not (run / "policy" / "backbone.safetensors").exists()  # the base weights stay where they are
    for cmd in (
        ["evaluate", str(run), "--dataset", str(docs_ds / "test"), "--json"],
        ["replay", str(run), "--dataset", str(docs_ds / "test"), "--episode", "0", "--json"],
        ["rollout", str(run), "--task", "A", "--trials", "1", "--max-duration", "0.5", "--json"],
    ):
        result = runner.invoke(app, cmd)
        assert result.exit_code == 0, (cmd[0], result.output)


@pytest.mark.slow
def test_other_base_weights_are_refused_with_one_line(
    checkpoints: dict[str, Path], docs_ds: Path, tmp_path: Path
) -> None:
    import shutil

    import torch
    from safetensors.torch import load_file, save_file

    base = tmp_path / "base"
    shutil.copytree(checkpoints["qwen2.5-vl"], base)
    run = tmp_path / "RUN"
    args = ["train", str(docs_ds), "--out", str(run), "--preset", "magvla-7b", "--model-id", str(base)]
    assert runner.invoke(app, [*args, "--steps", "1", "--batch-size", "2", "--image-size", "112"]).exit_code == 0
    weights = load_file(str(base / "model.safetensors"))
    name = next(iter(weights))
    weights[name] = weights[name] + torch.ones_like(weights[name])
    save_file(weights, str(base / "model.safetensors"), metadata={"format": "pt"})
    result = runner.invoke(app, ["evaluate", str(run), "--dataset", str(docs_ds / "test")])
    assert result.exit_code == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "trained on base weights" in lines[0] and str(base) in lines[0]


@pytest.mark.parametrize("offline", [None, "1"])
@pytest.mark.parametrize("preset", ["magvla-7b", "magvla-3b", "gemma3-4b", "minicpm-v"])
def test_missing_weights_are_one_line_without_a_network_attempt(
    preset: str, offline: str | None, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import time

    from magvla_model.backbones import build_backbone
    from magvla_model.backbones.base import WeightsMissing
    from magvla_model.presets import get_preset

    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))  # an empty cache
    if offline is None:
        monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    else:
        monkeypatch.setenv("HF_HUB_OFFLINE", offline)
    start = time.monotonic()
    with pytest.raises(WeightsMissing, match=r"the weights are not on this machine; download them .* --model-id DIR"):
        build_backbone(get_preset(preset).policy.backbone)
    assert time.monotonic() - start < 5.0  # refused at once: no retries against an unreachable hub


@pytest.fixture(scope="module")
def qwen_run(checkpoints: dict[str, Path], docs_ds: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("qwenrun") / "RUN"
    options = ["--model-id", str(checkpoints["qwen2.5-vl"]), "--steps", "3", "--batch-size", "2", "--image-size", "112"]
    result = runner.invoke(app, train_argv(docs_ds, run, "magvla-7b", *options, "--lr", "0.01"))
    assert result.exit_code == 0, result.output
    return run


def _inputs():
    import numpy as np

    frames = np.random.default_rng(0).integers(0, 255, (1, 4, 112, 112, 3), dtype=np.uint8)
    return frames, ["push the cargo through the channel"]


@pytest.mark.slow
def test_plain_peft_loads_the_adapter_to_the_same_outputs(qwen_run: Path, checkpoints: dict[str, Path]) -> None:
    import torch
    from peft import PeftModel
    from transformers import AutoModelForImageTextToText

    from magvla_model.policy import MagVLAPolicy

    policy = MagVLAPolicy.from_pretrained(qwen_run / "policy").eval()
    dtype = torch.bfloat16  # the magvla-7b preset trains in bf16
    base = AutoModelForImageTextToText.from_pretrained(checkpoints["qwen2.5-vl"], dtype=dtype).eval()
    plain = AutoModelForImageTextToText.from_pretrained(checkpoints["qwen2.5-vl"], dtype=dtype).eval()
    peft_model = PeftModel.from_pretrained(base, str(qwen_run / "policy")).eval()
    ids = torch.randint(0, 250, (2, 16), generator=torch.Generator().manual_seed(0))
    for model in (policy.backbone.vlm, peft_model, plain):  # compare in fp32: the same weights, no bf16 rounding
        model.float()
    with torch.no_grad():
        ours = policy.backbone.vlm.language_model(input_ids=ids).last_hidden_state
        theirs = peft_model.base_model.model.model.language_model(input_ids=ids).last_hidden_state
        without = plain.model.language_model(input_ids=ids).last_hidden_state
    # same weights; the rotary tables differ in the last bits (bf16 round trip of a buffer): fp32-noise tolerance
    torch.testing.assert_close(ours, theirs, rtol=1e-3, atol=1e-4)
    assert (ours - without).abs().max() > 20 * (ours - theirs).abs().max()  # the adapter is really applied


@pytest.mark.slow
def test_export_merged_reloads_to_the_same_outputs(qwen_run: Path, tmp_path: Path) -> None:
    import torch
    from transformers import AutoModelForImageTextToText, AutoProcessor

    from magvla_model.policy import MagVLAPolicy

    result = runner.invoke(app, ["export", str(qwen_run), "--out", str(tmp_path / "MERGED"), "--merged", "--json"])
    assert result.exit_code == 0, result.output
    AutoModelForImageTextToText.from_pretrained(tmp_path / "MERGED" / "backbone")  # plain transformers loads it
    AutoProcessor.from_pretrained(tmp_path / "MERGED" / "backbone")
    frames, prompts = _inputs()
    original = MagVLAPolicy.from_pretrained(qwen_run / "policy").eval()
    merged = MagVLAPolicy.from_pretrained(tmp_path / "MERGED").eval()
    assert merged.config.backbone.lora is None and not merged.backbone.lora_enabled
    with torch.no_grad():
        a, _ = original.backbone(frames, prompts)
        b, _ = merged.backbone(frames, prompts)
    # the preset runs in bf16: merging rounds W + BA once where the adapter path rounds twice, a few bf16 ulps
    assert float((a - b).abs().max()) <= 0.02 * float(a.abs().max())
    assert float((a - b).abs().mean()) <= 0.01 * float(a.abs().mean())
    heads = {k: v for k, v in original.state_dict().items() if not k.startswith("backbone.")}
    for k, v in heads.items():
        assert torch.equal(v, merged.state_dict()[k]), k
    result = runner.invoke(app, ["export", str(qwen_run), "--out", str(tmp_path / "ADAPTER")])
    assert result.exit_code == 0 and (tmp_path / "ADAPTER" / "adapter_config.json").is_file()
    again = runner.invoke(app, ["export", str(qwen_run), "--out", str(tmp_path / "ADAPTER")])
    assert again.exit_code == 2 and "already exists" in again.stderr


@pytest.mark.slow
def test_runs_saved_before_the_peft_format_still_load(qwen_run: Path, tmp_path: Path) -> None:
    import dataclasses
    import shutil

    import torch
    from safetensors.torch import load_file, save_file

    from magvla_model.backbones.base import PEFT_PREFIX
    from magvla_model.policy import MagVLAPolicy

    old = tmp_path / "old_policy"
    shutil.copytree(qwen_run / "policy", old)
    adapter = load_file(str(old / "adapter_model.safetensors"))
    save_file({k.removeprefix(PEFT_PREFIX): v for k, v in adapter.items()}, str(old / "adapter_model.safetensors"))
    lora = MagVLAPolicy.from_pretrained(qwen_run / "policy").config.backbone.lora
    (old / "adapter_config.json").write_text(json.dumps(dataclasses.asdict(lora)))  # magvla's own dict, as before
    frames, prompts = _inputs()
    with torch.no_grad():
        a, _ = MagVLAPolicy.from_pretrained(qwen_run / "policy").eval().backbone(frames, prompts)
        b, _ = MagVLAPolicy.from_pretrained(old).eval().backbone(frames, prompts)
    torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_a_missing_weights_folder_says_what_to_download_into_it(docs_ds: Path, tmp_path: Path) -> None:
    missing = tmp_path / "weights" / "Qwen2.5-VL-7B-Instruct"
    args = ["train", str(docs_ds), "--out", str(tmp_path / "RUN"), "--preset", "magvla-7b", "--model-id", str(missing)]
    result = runner.invoke(app, args)
    assert result.exit_code == 2 and not (tmp_path / "RUN").exists()
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and f"hf download Qwen/Qwen2.5-VL-7B-Instruct --local-dir {missing}" in lines[0]


def test_a_weights_folder_with_only_a_pickle_is_refused_without_running_it(
    checkpoints: dict[str, Path], tmp_path: Path
) -> None:
    """A downloaded model folder whose weights are ``pytorch_model.bin`` (a pickle) instead of safetensors: refused
    in one line; the pickle is never loaded (its payload would run)."""
    import pickle
    import shutil
    from dataclasses import replace

    from magvla_model.backbones import build_backbone
    from magvla_model.backbones.base import WeightsMissing
    from magvla_model.presets import get_preset

    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self) -> tuple:
            return (Path.write_text, (marker, "code from a weights folder ran"))

    folder = tmp_path / "weights"
    shutil.copytree(checkpoints["qwen2.5-vl"], folder)
    for f in folder.glob("*.safetensors*"):
        f.unlink()
    (folder / "pytorch_model.bin").write_bytes(pickle.dumps({"x": Payload()}))
    backbone = get_preset(PRESET_OF["qwen2.5-vl"]).policy.backbone
    with pytest.raises(WeightsMissing, match=r"weights: cannot load the weights") as info:
        build_backbone(replace(backbone, model_id=str(folder)))
    assert "\n" not in str(info.value) and not marker.exists()
