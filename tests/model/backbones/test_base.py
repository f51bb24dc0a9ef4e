"""What every backbone shares (backbones/base.py): the FrameBackbone interface of each registered tiny backbone,
LM-only LoRA, per-frame encoding, left padding, the registry."""

import numpy as np
import pytest

from magvla_model.backbones import build_backbone
from magvla_model.config import BackboneConfig
from tests.model.conftest import TINY_BACKBONES


@pytest.mark.parametrize("name", TINY_BACKBONES)
def test_hidden_states_and_mask_shapes_with_left_padded_prompts(name: str) -> None:
    bb = build_backbone(BackboneConfig(name=name, image_size=56))
    frames = np.zeros((2, 4, 56, 56, 3), np.uint8)
    hidden, mask = bb(frames, ["short", "a much longer prompt than the other one"])
    assert hidden.shape[0] == 2 and hidden.shape[2] == bb.hidden_size and mask.shape == hidden.shape[:2]
    assert int(mask[1].sum()) == hidden.shape[1]  # the longest prompt has no padding
    assert int(mask[0].sum()) < hidden.shape[1] and not bool(mask[0, 0])  # padding on the left
    assert int(mask[0].sum()) > 4 * 4  # at least the image tokens of 4 frames


@pytest.mark.parametrize("name", TINY_BACKBONES)
def test_lora_goes_into_the_language_model_only(name: str) -> None:
    bb = build_backbone(BackboneConfig(name=name))
    lora = [n for n, _ in bb.named_parameters() if "lora_" in n]
    assert lora and all("language_model" in n for n in lora)
    assert not any("visual" in n or "vision" in n for n in lora)
    trainable = [n for n, p in bb.named_parameters() if p.requires_grad]
    assert set(trainable) == set(lora)  # the base weights and the vision tower are frozen


@pytest.mark.parametrize("name", TINY_BACKBONES)
def test_frames_are_encoded_independently(name: str) -> None:
    bb = build_backbone(BackboneConfig(name=name))
    frames = np.random.default_rng(0).integers(0, 255, (3, 56, 56, 3), dtype=np.uint8)
    together = bb.encode_frames(frames)
    alone = [bb.encode_frames(frames[i : i + 1])[0] for i in range(3)]
    for a, b in zip(together, alone, strict=True):
        assert (a - b).abs().max() < 1e-5


def test_without_lora_everything_is_frozen() -> None:
    bb = build_backbone(BackboneConfig(lora=None))
    assert not any(p.requires_grad for p in bb.parameters())


def test_every_configurable_backbone_is_registered_once() -> None:
    from magvla_model.backbones import BACKBONE_CLASSES, GemmaVLBackbone, MiniCPMVBackbone, QwenVLBackbone
    from magvla_model.backbones.base import register_backbone
    from magvla_model.config import BACKBONES

    assert set(BACKBONE_CLASSES) == set(BACKBONES)  # BackboneConfig accepts exactly what build_backbone builds
    assert BACKBONE_CLASSES["gemma3-4b"] is GemmaVLBackbone and BACKBONE_CLASSES["minicpm-v-4.6"] is MiniCPMVBackbone
    assert BACKBONE_CLASSES["qwen2.5-vl-7b"] is QwenVLBackbone
    with pytest.raises(ValueError, match="registered twice"):
        register_backbone("gemma3-4b")(QwenVLBackbone)


def test_left_pad_pads_on_the_left_and_masks_the_padding() -> None:
    from magvla_model.backbones.base import left_pad

    ids, mask = left_pad([[5, 6, 7], [8]], pad_id=0)
    assert ids.tolist() == [[5, 6, 7], [0, 0, 8]] and mask.tolist() == [[1, 1, 1], [0, 0, 1]]


def test_cpu_fp32_conv_is_the_float32_convolution_rounded_once() -> None:
    import torch
    from torch import nn

    from magvla_model.backbones.base import CpuFp32Conv2d

    torch.manual_seed(0)
    plain = nn.Conv2d(3, 8, 14, stride=14).to(torch.bfloat16)
    ours = CpuFp32Conv2d(3, 8, 14, stride=14).to(torch.bfloat16)
    ours.load_state_dict(plain.state_dict())  # the same parameters under the same names
    x = torch.rand(2, 3, 14, 140).to(torch.bfloat16)
    with torch.no_grad():
        out = ours(x)
        reference = nn.functional.conv2d(x.float(), plain.weight.float(), plain.bias.float(), stride=14)
        assert out.dtype == torch.bfloat16 and torch.equal(out, reference.to(torch.bfloat16))
        step = 2.0**-7 * float(reference.abs().max())  # one bf16 step at the outputs' largest magnitude
        assert float((plain(x).float() - out.float()).abs().max()) <= step  # what PyTorch's own kernel gives
        x32 = torch.rand(1, 3, 28, 28)
        plain32, ours32 = nn.Conv2d(3, 8, 14, stride=14), CpuFp32Conv2d(3, 8, 14, stride=14)
        ours32.load_state_dict(plain32.state_dict())
        assert torch.equal(plain32(x32), ours32(x32))  # float32 inputs: untouched


@pytest.mark.parametrize("name", ["gemma3-tiny", "minicpm-v-tiny"])
def test_a_bf16_backbone_computes_its_patch_embeddings_in_float32_on_the_cpu(name: str) -> None:
    import torch
    from torch import nn

    from magvla_model.backbones.base import CpuFp32Conv2d

    torch.manual_seed(0)
    bb = build_backbone(BackboneConfig(name=name, bf16=True, image_size=56))
    convs = [m for m in bb.vlm.modules() if isinstance(m, nn.Conv2d)]
    assert convs and all(type(m) is CpuFp32Conv2d for m in convs)
    frames = np.random.default_rng(0).integers(0, 255, (2, 56, 56, 3), dtype=np.uint8)
    with torch.no_grad():
        ours = bb.encode_frames(frames)
        for m in convs:
            m.__class__ = nn.Conv2d  # PyTorch's own bf16 kernel
        theirs = bb.encode_frames(frames)
    for a, b in zip(ours, theirs, strict=True):
        assert a.dtype == torch.bfloat16 and a.shape == b.shape
        assert float((a.float() - b.float()).abs().mean()) <= 0.02 * float(b.float().abs().mean())
