from pathlib import Path

import pytest
import torch

from magvla_model.policy import MagVLAPolicy
from tests.model.conftest import TINY_BACKBONES, make_policy


@pytest.mark.parametrize(
    ("kind", "backbone"),
    [
        ("act", "qwen2.5-vl-tiny"),
        ("mlp", "qwen2.5-vl-tiny"),
        ("diffusion", "qwen2.5-vl-tiny"),
        ("flow", "qwen2.5-vl-tiny"),
        ("act", "gemma3-tiny"),
    ],
)
def test_each_head_lowers_its_loss_on_a_small_batch(kind: str, backbone: str, batch: dict) -> None:
    policy = make_policy(kind, backbone)
    policy.train()
    features = [policy.backbone.encode_frames(batch["frames"][i]) for i in range(3)]
    b = dict(batch, frames=None, frame_features=features)
    opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=3e-3)
    torch.manual_seed(1)
    losses = []
    for _ in range(30):
        out = policy(b)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        losses.append(out["loss"].item())
    first, last = sum(losses[:5]) / 5, sum(losses[-5:]) / 5  # generative objectives are noisy step to step
    assert last < 0.7 * first, (kind, first, last)


@pytest.mark.parametrize("backbone", TINY_BACKBONES)
def test_gradients_reach_only_lora_heads_state_projection_and_phase(backbone: str, batch: dict) -> None:
    policy = make_policy("act", backbone)
    policy.train()
    policy(batch)["loss"].backward()
    with_grad = {n for n, p in policy.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}
    assert any("lora_" in n for n in with_grad)
    assert any(n.startswith("state_token.") for n in with_grad)
    assert any(n.startswith("phase_head.mlp") for n in with_grad)
    assert any(n.startswith("phase_head.phase_tokens") for n in with_grad)
    assert any(n.startswith("head.") for n in with_grad)
    allowed = ("state_token.", "phase_head.", "head.")
    assert all("lora_" in n or n.startswith(allowed) for n in with_grad)
    assert not any("visual" in n or "vision" in n for n, p in policy.named_parameters() if p.requires_grad)


def test_outputs_are_chunks_in_ticks_and_phase_probabilities(batch: dict) -> None:
    policy = make_policy("act").eval()
    chunk, probs = policy.predict(batch["frames"], batch["prompts"], batch["state"], batch["state_history"])
    assert chunk.shape == (3, 5, 4) and probs.shape == (3, 2)
    torch.testing.assert_close(probs.sum(-1), torch.ones(3))
    counts = policy.trainable_parameters()
    assert counts["trainable"] == counts["lora"] + counts["heads"] and counts["frozen"] > 0


@pytest.mark.parametrize(
    ("kind", "backbone"), [("act", "qwen2.5-vl-tiny"), ("diffusion", "qwen2.5-vl-tiny"), ("flow", "gemma3-tiny")]
)
def test_save_and_load_reproduce_outputs_exactly(kind: str, backbone: str, batch: dict, tmp_path: Path) -> None:
    policy = make_policy(kind, backbone).eval()
    with torch.no_grad():  # make the LoRA weights non-trivial (lora_B starts at zero)
        for n, p in policy.named_parameters():
            if "lora_B" in n:
                p.add_(0.01)
    args = (batch["frames"], batch["prompts"], batch["state"], batch["state_history"])
    chunk, probs = policy.predict(*args, generator=torch.Generator().manual_seed(3))
    policy.save(tmp_path / "policy")
    for name in ("config.json", "stats.json", "heads.safetensors", "adapter_model.safetensors", "processor"):
        assert (tmp_path / "policy" / name).exists(), name
    loaded = MagVLAPolicy.from_pretrained(tmp_path / "policy").eval()
    chunk2, probs2 = loaded.predict(*args, generator=torch.Generator().manual_seed(3))
    assert torch.equal(chunk, chunk2) and torch.equal(probs, probs2)


def test_loading_something_else_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not a saved Mag-VLA policy"):
        MagVLAPolicy.from_pretrained(tmp_path)


def _no_model_built(monkeypatch: pytest.MonkeyPatch) -> None:
    """From here on, building a MagVLAPolicy fails the test: what follows checks a folder without loading it."""

    def build(*args: object, **kwargs: object) -> None:
        raise AssertionError("the check builds no model")

    monkeypatch.setattr(MagVLAPolicy, "__init__", build)


@pytest.mark.parametrize("damage", ["missing", "cut short"])
@pytest.mark.parametrize("name", ["adapter_model.safetensors", "backbone.safetensors", "heads.safetensors"])
def test_a_missing_or_cut_weights_file_is_named_and_never_replaced_by_defaults(
    name: str, damage: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    make_policy("act").save(tmp_path / "policy")
    weights = tmp_path / "policy" / name
    if damage == "missing":  # a LoRA run without its adapter, a tiny run without its base: not a default model
        weights.unlink()
    else:
        weights.write_bytes(weights.read_bytes()[:-64])
    expected = f"{weights}: {'missing' if damage == 'missing' else 'damaged or cut short'}"
    with pytest.raises(ValueError, match=expected):
        MagVLAPolicy.from_pretrained(tmp_path / "policy")
    _no_model_built(monkeypatch)
    with pytest.raises(ValueError, match=expected):
        MagVLAPolicy.check_saved(tmp_path / "policy")


@pytest.mark.parametrize("damage", [b"{not json", b"[1, 2]", b"\xff\xfe"])
def test_a_damaged_base_record_is_named(damage: bytes, tmp_path: Path) -> None:
    make_policy("act").save(tmp_path / "policy")
    (tmp_path / "policy" / "base.json").write_bytes(damage)
    for load in (MagVLAPolicy.from_pretrained, MagVLAPolicy.check_saved):
        with pytest.raises(ValueError, match=f"{tmp_path / 'policy' / 'base.json'}: damaged"):
            load(tmp_path / "policy")


def test_the_check_of_a_saved_policy_builds_no_model_and_names_missing_hub_weights(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import json

    policy = make_policy("flow")
    policy.save(tmp_path / "policy")
    _no_model_built(monkeypatch)
    assert MagVLAPolicy.check_saved(tmp_path / "policy") == policy.config
    config = json.loads((tmp_path / "policy" / "config.json").read_text())
    config["backbone"] |= {"name": "qwen2.5-vl-7b", "model_id": str(tmp_path / "weights" / "Qwen2.5-VL-7B")}
    (tmp_path / "policy" / "config.json").write_text(json.dumps(config))
    (tmp_path / "policy" / "backbone.safetensors").unlink()  # a hub backbone's base is not saved with the policy
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    with pytest.raises(ValueError, match="Qwen2.5-VL-7B: the weights are not on this machine"):
        MagVLAPolicy.check_saved(tmp_path / "policy")


def test_history_lengths_are_checked(batch: dict) -> None:
    policy = make_policy("act").eval()
    with pytest.raises(ValueError, match="4-frame histories, got 3"):
        policy.predict(batch["frames"][:, :3], batch["prompts"], batch["state"], batch["state_history"])
    with pytest.raises(ValueError, match="4 past states, got 2"):
        policy.predict(batch["frames"], batch["prompts"], batch["state"], batch["state_history"][:, :2])


@pytest.mark.parametrize("backbone", TINY_BACKBONES)
def test_bf16_backbones_run(backbone: str, batch: dict) -> None:
    from magvla_model.config import BackboneConfig, HeadConfig, PolicyConfig

    config = PolicyConfig(backbone=BackboneConfig(name=backbone, bf16=True), head=HeadConfig(d_model=64, heads=4))
    policy = MagVLAPolicy(config).eval()
    assert next(policy.backbone.vlm.parameters()).dtype == torch.bfloat16
    chunk, _ = policy.predict(batch["frames"], batch["prompts"], batch["state"], batch["state_history"])
    assert chunk.dtype == torch.float32 and torch.isfinite(chunk).all()


def test_ddim_sampling_stays_bounded_with_an_untrained_denoiser(batch: dict) -> None:
    """An untrained (or poorly trained) denoiser must not blow up at the noisiest steps (alpha_bar ~ 1e-5)."""
    policy = make_policy("diffusion").eval()
    with torch.no_grad():
        for p in policy.head.parameters():  # a denoiser far off the noise it should predict
            p.add_(torch.randn_like(p))
    chunk, _ = policy.predict(batch["frames"], batch["prompts"], batch["state"], batch["state_history"])
    normalised = policy.norm_action(chunk)
    assert normalised.abs().max() <= policy.config.head.clip_sample + 1e-4


def test_the_motion_token_gives_the_decoder_the_arms_last_steps(batch: dict, tmp_path: Path) -> None:
    from dataclasses import replace

    base = make_policy("act")
    policy = MagVLAPolicy(replace(base.config, motion_token=True), base.stats, backbone=base.backbone).eval()
    args = (batch["frames"], batch["prompts"], batch["state"])
    history = batch["state_history"]
    # the same current state, other past steps: the paper's decoder cannot tell them apart, this one can
    moved = history.clone()
    moved[:, :-1] -= torch.tensor([40.0, -25.0, 10.0, 30.0])
    h, m, _ = policy.encode(batch["frames"], batch["prompts"], batch["state"], history)
    assert h.shape[1] == m.shape[1] == base.encode(*args, history)[0].shape[1] + 1
    chunk, _ = policy.predict(*args, history)
    assert not torch.allclose(chunk, policy.predict(*args, moved)[0])
    policy.save(tmp_path / "policy")
    loaded = MagVLAPolicy.from_pretrained(tmp_path / "policy").eval()
    assert loaded.config.motion_token and torch.equal(chunk, loaded.predict(*args, history)[0])


def test_motion_token_dropout_masks_the_token_in_training_only(batch: dict, tmp_path: Path) -> None:
    from dataclasses import replace

    base = make_policy("act")
    config = replace(base.config, motion_token=True, motion_token_dropout=0.5)
    policy = MagVLAPolicy(config, base.stats, backbone=base.backbone)
    args = (batch["frames"], batch["prompts"], batch["state"], batch["state_history"])
    policy.train()
    torch.manual_seed(3)
    kept = torch.stack([policy.encode(*args)[1][:, -1] for _ in range(40)]).float()  # (40 draws, B)
    assert 0.3 < kept.mean().item() < 0.7  # about half of the samples lose the token
    assert 0 < kept[:, 0].sum() < 40  # per sample, not per batch
    policy.eval()  # never at inference: the token is always there, and the output does not vary
    assert bool(policy.encode(*args)[1][:, -1].all())
    chunk, _ = policy.predict(*args)
    assert torch.equal(chunk, policy.predict(*args)[0])
    policy.save(tmp_path / "policy")
    assert MagVLAPolicy.from_pretrained(tmp_path / "policy").config.motion_token_dropout == 0.5
    with pytest.raises(ValueError, match="needs PolicyConfig.motion_token"):
        replace(base.config, motion_token_dropout=0.5)
    with pytest.raises(ValueError, match=r"\[0, 1\)"):
        replace(config, motion_token_dropout=1.0)
