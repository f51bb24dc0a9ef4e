"""What every backbone shares: the offline tokenizer, LM-only LoRA, per-frame feature batching, left padding."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np
import torch
from torch import nn

from magvla_model.config import LoRAConfig


def byte_tokenizer(special_tokens: list[str]) -> Any:
    """A byte-level BPE tokenizer with no merges (256 byte tokens + the specials): no files from a hub."""
    from transformers import Qwen2Tokenizer
    from transformers.convert_slow_tokenizer import bytes_to_unicode

    vocab = {c: i for i, c in enumerate(bytes_to_unicode().values())}
    tokenizer = Qwen2Tokenizer(vocab=vocab, merges=[])
    tokenizer.add_tokens(special_tokens, special_tokens=True)
    return tokenizer


def lora_language_model(vlm: nn.Module, lora: LoRAConfig) -> nn.Module:
    """Inject LoRA adapters into the language model's projections only.

    The vision towers have projections of the same names (Qwen's vision MLP, SigLIP's attention), so the targets
    are a regex anchored on ``language_model``.
    """
    from peft import LoraConfig, inject_adapter_in_model

    targets = "|".join(lora.targets)
    cfg = LoraConfig(
        r=lora.r, lora_alpha=lora.alpha, lora_dropout=lora.dropout, target_modules=rf".*language_model.*\.({targets})"
    )
    return inject_adapter_in_model(cfg, vlm)


class SavedProcessor:
    """A tokenizer and an image processor saved together, like an HF processor."""

    def __init__(self, tokenizer: Any, image_processor: Any) -> None:
        self.tokenizer, self.image_processor = tokenizer, image_processor

    def save_pretrained(self, directory: str) -> None:
        self.tokenizer.save_pretrained(directory)
        self.image_processor.save_pretrained(directory)


class FrameBackbone(nn.Module, ABC):
    """Base of the backbones: subclasses implement ``encode_frames``; the window batching lives here."""

    def _adopt(self, full: Any, config: Any) -> None:
        """Keep the multimodal model without its LM head, apply bf16, freeze it and add LM-only LoRA."""
        self.vlm = full.model
        if config.bf16:
            self.vlm.to(torch.bfloat16)
        self.hidden_size = int(full.config.text_config.hidden_size)
        self.vlm.requires_grad_(False)
        self.lora_enabled = config.lora is not None
        if config.lora is not None:
            self.vlm = lora_language_model(self.vlm, config.lora)
        self.processor = SavedProcessor(self.tokenizer, self.image_processor)

    @property
    def device(self) -> torch.device:
        """Where the model's weights are (inputs are moved there)."""
        return next(self.vlm.parameters()).device

    @abstractmethod
    def encode_frames(self, frames: np.ndarray) -> list[torch.Tensor]:
        """Vision features (tokens, D) of each of N frames (N, H, W, 3), each encoded independently."""

    def window_features(
        self, frames: np.ndarray | None, frame_features: list[list[torch.Tensor]] | None
    ) -> list[list[torch.Tensor]]:
        """Per sample, per frame features: the given ones, or frames (B, T, H, W, 3) encoded in one batch."""
        if frame_features is not None:
            return frame_features
        if frames is None:
            raise ValueError("give frames or frame_features")
        b, t = frames.shape[:2]
        flat = self.encode_frames(frames.reshape(b * t, *frames.shape[2:]))
        return [flat[i * t : (i + 1) * t] for i in range(b)]


def left_pad(rows: list[list[int]], pad_id: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(input_ids, attention_mask) (B, L), padded on the left so every sample ends with its own tokens."""
    width = max(len(r) for r in rows)
    ids = torch.tensor([[pad_id] * (width - len(r)) + r for r in rows])
    mask = torch.tensor([[0] * (width - len(r)) + [1] * len(r) for r in rows])
    return ids, mask
