"""Qwen2.5-VL (backbones/qwen.py): the published 7B architecture for the GPU benchmark, the tiny variant's tokens."""

import numpy as np

from magvla_model.backbones import build_backbone
from magvla_model.config import BackboneConfig


def test_the_7b_benchmark_configuration_is_the_published_architecture() -> None:
    import torch
    from transformers import Qwen2_5_VLForConditionalGeneration

    from magvla_model.backbones.qwen import qwen25_vl_7b_config, tiny_processor

    with torch.device("meta"):  # shapes only: no memory, no weights
        model = Qwen2_5_VLForConditionalGeneration(qwen25_vl_7b_config(tiny_processor(448)))
    total = sum(p.numel() for p in model.parameters())
    vision = sum(p.numel() for p in model.model.visual.parameters())
    assert round(total / 1e9, 2) == 8.29 and round(vision / 1e6) == 677


def test_each_frame_becomes_its_merged_patch_tokens_between_vision_markers() -> None:
    bb = build_backbone(BackboneConfig(name="qwen2.5-vl-tiny", image_size=56))
    features = bb.encode_frames(np.zeros((2, 56, 56, 3), np.uint8))
    assert [tuple(f.shape) for f in features] == [(4, bb.hidden_size)] * 2  # (56 / 14 / 2)^2 merged patches
    hidden, mask = bb(np.zeros((1, 3, 56, 56, 3), np.uint8), ["go"])
    prompt = len(bb.processor.tokenizer("go", add_special_tokens=False)["input_ids"])
    assert hidden.shape[1] >= 3 * (4 + 2) + prompt and bool(mask.all())
