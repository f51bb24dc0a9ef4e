"""Gemma-3-4B (hub id or local path; ``tiny``: random, from a config, offline) as a Mag-VLA backbone.

    frames ──► SigLIP vision tower + projector (frozen), per frame ──► mm_tokens_per_image tokens each
    [<start_of_image> <image_soft_token> x N <end_of_image>] x 4 + prompt ──► language model (LoRA)
    token_type_ids mark the image tokens (Gemma 3 attends bidirectionally within an image)

Each frame is its own image, so the frame-feature cache is exact here too. The real Gemma-3 vision tower has a
fixed input size (896 px, 256 tokens per image); ``image_size`` applies to the tiny variant only.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from magvla_model.backbones.base import FrameBackbone, left_pad, register_backbone
from magvla_model.backbones.tiny import SavedProcessor, byte_tokenizer, tiny_text_config, tiny_vision_config
from magvla_model.config import BackboneConfig

HUB_IDS = {"gemma3-4b": "google/gemma-3-4b-it"}
SPECIAL_TOKENS = ["<pad>", "<bos>", "<start_of_image>", "<end_of_image>", "<image_soft_token>"]


def tiny_gemma(image_size: int, tokenizer: Any = None) -> tuple[Any, SavedProcessor]:
    """(model, processor): a randomly initialised Gemma 3 of the real architecture."""
    from transformers import Gemma3Config, Gemma3ForConditionalGeneration, Gemma3ImageProcessor

    tok = tokenizer if tokenizer is not None else byte_tokenizer(SPECIAL_TOKENS)
    ids = {t: tok.convert_tokens_to_ids(t) for t in SPECIAL_TOKENS}
    patches = image_size // 14
    config = Gemma3Config(
        text_config=tiny_text_config(
            len(tok),
            sliding_window=64,
            pad_token_id=ids["<pad>"],
            bos_token_id=ids["<bos>"],
            eos_token_id=ids["<pad>"],
        ),
        vision_config=tiny_vision_config(image_size),
        mm_tokens_per_image=(patches // 2) ** 2,
        boi_token_index=ids["<start_of_image>"],
        eoi_token_index=ids["<end_of_image>"],
        image_token_index=ids["<image_soft_token>"],
    )
    torch.manual_seed(0)
    model = Gemma3ForConditionalGeneration(config)
    processor = Gemma3ImageProcessor(size={"height": image_size, "width": image_size}, do_pan_and_scan=False)
    return model, SavedProcessor(tok, processor)


@register_backbone("gemma3-tiny", *HUB_IDS)
class GemmaVLBackbone(FrameBackbone):
    """Gemma 3 behind the same interface as ``QwenVLBackbone``."""

    def __init__(self, config: BackboneConfig) -> None:
        super().__init__()
        full = self._load(config, lambda: tiny_gemma(config.image_size), HUB_IDS, "Gemma3ForConditionalGeneration")
        self.tokens_per_frame = int(full.config.mm_tokens_per_image)
        self._ids = {
            t: self.tokenizer.convert_tokens_to_ids(t)
            for t in ("<start_of_image>", "<end_of_image>", "<image_soft_token>")
        }

    def _dtype(self) -> torch.dtype:
        return next(self.vlm.vision_tower.parameters()).dtype

    def encode_frames(self, frames: np.ndarray) -> list[torch.Tensor]:
        """Vision features of each frame (tokens_per_frame, D), computed independently per frame."""
        pixels = self.image_processor(images=list(frames), return_tensors="pt")["pixel_values"]
        with torch.no_grad():
            out = self.vlm.get_image_features(pixels.to(self.device, self._dtype()), return_dict=True)
        return list(out.pooler_output)

    def forward(
        self, frames: np.ndarray | None, prompts: list[str], frame_features: list[list[torch.Tensor]] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        frame_features = self.window_features(frames, frame_features)
        t = len(frame_features[0])
        image = (
            [self._ids["<start_of_image>"]]
            + [self._ids["<image_soft_token>"]] * self.tokens_per_frame
            + [self._ids["<end_of_image>"]]
        )
        rows = [image * t + self.tokenizer(p, add_special_tokens=False)["input_ids"] for p in prompts]
        pad = self.tokenizer.pad_token_id if self.tokenizer.pad_token_id is not None else 0
        input_ids, mask = left_pad(rows, pad)
        token_type = (input_ids == self._ids["<image_soft_token>"]).long()
        from transformers.modeling_outputs import BaseModelOutputWithPooling

        pooled = torch.stack([f for sample in frame_features for f in sample])  # (B*T, tokens, D)
        input_ids, mask, token_type = input_ids.to(self.device), mask.to(self.device), token_type.to(self.device)
        out = self.vlm(
            input_ids=input_ids,
            attention_mask=mask,
            token_type_ids=token_type,
            mm_encoder_outputs={"image": BaseModelOutputWithPooling(pooler_output=pooled)},
        )
        return out.last_hidden_state, mask.bool()
