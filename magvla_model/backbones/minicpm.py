"""MiniCPM-V 4.6 (transformers-native ``MiniCPMV4_6*``; ``tiny``: random, from a config, offline).

The paper does not say which MiniCPM-V it used; older MiniCPM-V releases need ``trust_remote_code`` and cannot run
offline, so magvla uses the version transformers ships natively (4.6: SigLIP-style NaViT vision tower with a
window merger, Qwen3.5 language model).

    frames ──► NaViT-packed patches, one image per frame (no slicing) ──► vision tower + mergers (frozen)
       ──► (S/56)^2 tokens per frame at the default 16x downsampling
    [<image> <|image_pad|> x N </image>] x 4 + prompt ──► language model (LoRA) ──► hidden (B, L, D)
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from magvla_model.backbones.base import FrameBackbone, left_pad, register_backbone
from magvla_model.backbones.tiny import SavedProcessor, byte_tokenizer, tiny_text_config, tiny_vision_config
from magvla_model.config import BackboneConfig

HUB_IDS = {"minicpm-v-4.6": "openbmb/MiniCPM-V-4.6"}
SPECIAL_TOKENS = ["<pad>", "<image>", "</image>", "<|image_pad|>"]


def tiny_minicpm(image_size: int, tokenizer: Any = None) -> tuple[Any, SavedProcessor]:
    """(model, processor): a randomly initialised MiniCPM-V 4.6 of the real architecture."""
    from transformers.models.minicpmv4_6.configuration_minicpmv4_6 import MiniCPMV4_6Config
    from transformers.models.minicpmv4_6.image_processing_minicpmv4_6 import MiniCPMV4_6ImageProcessor
    from transformers.models.minicpmv4_6.modeling_minicpmv4_6 import MiniCPMV4_6ForConditionalGeneration

    tok = tokenizer if tokenizer is not None else byte_tokenizer(SPECIAL_TOKENS)
    config = MiniCPMV4_6Config(
        text_config=tiny_text_config(len(tok), model_type="qwen3_5_text", layer_types=["full_attention"] * 2),
        vision_config=tiny_vision_config(image_size),
        insert_layer_id=0,
        image_size=image_size,
        image_token_id=tok.convert_tokens_to_ids("<|image_pad|>"),
    )
    torch.manual_seed(0)
    model = MiniCPMV4_6ForConditionalGeneration(config)
    return model, SavedProcessor(tok, MiniCPMV4_6ImageProcessor(slice_mode=False, scale_resolution=image_size))


@register_backbone("minicpm-v-tiny", *HUB_IDS)
class MiniCPMVBackbone(FrameBackbone):
    """MiniCPM-V 4.6 behind the same interface as ``QwenVLBackbone``."""

    def __init__(self, config: BackboneConfig) -> None:
        super().__init__()
        self._load(config, lambda: tiny_minicpm(config.image_size), HUB_IDS, "AutoModelForImageTextToText")
        self._ids = {t: self.tokenizer.convert_tokens_to_ids(t) for t in ("<image>", "</image>", "<|image_pad|>")}

    def encode_frames(self, frames: np.ndarray) -> list[torch.Tensor]:
        """Vision features of each frame (tokens, D); frames are separate NaViT images, so independent."""
        out = self.image_processor(images=list(frames), slice_mode=False, return_tensors="pt")
        dtype = next(self.vlm.vision_tower.parameters()).dtype
        sizes = out["target_sizes"]
        sizes = sizes.to(self.device) if isinstance(sizes, torch.Tensor) else sizes
        with torch.no_grad():
            features = self.vlm.get_image_features(out["pixel_values"].to(self.device, dtype), sizes)
        return list(features.pooler_output)

    def forward(
        self, frames: np.ndarray | None, prompts: list[str], frame_features: list[list[torch.Tensor]] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        frame_features = self.window_features(frames, frame_features)
        rows = []
        for sample, prompt in zip(frame_features, prompts, strict=True):
            ids: list[int] = []
            for f in sample:
                ids += [self._ids["<image>"]] + [self._ids["<|image_pad|>"]] * int(f.shape[0]) + [self._ids["</image>"]]
            rows.append(ids + self.tokenizer(prompt, add_special_tokens=False)["input_ids"])
        pad = self.tokenizer.convert_tokens_to_ids("<pad>") if "<pad>" in self.tokenizer.get_vocab() else 0
        input_ids, mask = left_pad(rows, pad)
        from transformers.modeling_outputs import BaseModelOutputWithPooling

        pooled = [f for sample in frame_features for f in sample]
        input_ids, mask = input_ids.to(self.device), mask.to(self.device)
        out = self.vlm(
            input_ids=input_ids,
            attention_mask=mask,
            # a per-image list, as get_image_features returns it (the type hint says Tensor)
            mm_encoder_outputs={"image": BaseModelOutputWithPooling(pooler_output=pooled)},  # type: ignore[arg-type]
        )
        return out.last_hidden_state, mask.bool()
