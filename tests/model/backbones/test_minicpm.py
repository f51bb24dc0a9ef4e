"""MiniCPM-V 4.6 (backbones/minicpm.py): each frame a NaViT image of its own, between image markers."""

import numpy as np

from magvla_model.backbones import build_backbone
from magvla_model.backbones.minicpm import MiniCPMVBackbone
from magvla_model.config import BackboneConfig


def test_frames_become_their_own_image_tokens_between_markers() -> None:
    bb = build_backbone(BackboneConfig(name="minicpm-v-tiny", image_size=56))
    assert isinstance(bb, MiniCPMVBackbone)
    features = bb.encode_frames(np.zeros((2, 56, 56, 3), np.uint8))
    per_frame = int(features[0].shape[0])
    assert per_frame > 0 and [tuple(f.shape) for f in features] == [(per_frame, bb.hidden_size)] * 2
    hidden, mask = bb(np.zeros((1, 3, 56, 56, 3), np.uint8), ["push"])
    prompt = len(bb.tokenizer("push", add_special_tokens=False)["input_ids"])
    assert hidden.shape[1] == 3 * (per_frame + 2) + prompt and bool(mask.all())
