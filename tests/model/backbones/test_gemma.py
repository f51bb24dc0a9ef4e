"""Gemma 3 (backbones/gemma.py): each frame's soft tokens between its image markers, marked for the attention."""

import numpy as np

from magvla_model.backbones import build_backbone
from magvla_model.backbones.gemma import GemmaVLBackbone
from magvla_model.config import BackboneConfig


def test_frames_become_soft_tokens_between_image_markers() -> None:
    bb = build_backbone(BackboneConfig(name="gemma3-tiny", image_size=56))
    assert isinstance(bb, GemmaVLBackbone)
    assert bb.tokens_per_frame == (56 // 14 // 2) ** 2
    features = bb.encode_frames(np.zeros((3, 56, 56, 3), np.uint8))
    assert [tuple(f.shape) for f in features] == [(bb.tokens_per_frame, bb.hidden_size)] * 3
    hidden, mask = bb(np.zeros((1, 2, 56, 56, 3), np.uint8), ["push"])
    prompt = len(bb.tokenizer("push", add_special_tokens=False)["input_ids"])
    assert hidden.shape[1] == 2 * (bb.tokens_per_frame + 2) + prompt and bool(mask.all())
