"""Vision-language backbones: a batch of frame histories + prompts -> hidden states (B, L, D) and a mask.

Every backbone offers ``encode_frames(frames) -> per-frame features`` and ``forward(frames, prompts,
frame_features=None) -> (hidden, mask)``, plus ``hidden_size``, ``processor`` and ``lora_enabled``.
"""

from __future__ import annotations

from typing import Any

from magvla_model.backbones.base import BACKBONE_CLASSES
from magvla_model.backbones.gemma import HUB_IDS as GEMMA_HUB_IDS
from magvla_model.backbones.gemma import GemmaVLBackbone
from magvla_model.backbones.minicpm import HUB_IDS as MINICPM_HUB_IDS
from magvla_model.backbones.minicpm import MiniCPMVBackbone
from magvla_model.backbones.qwen import HUB_IDS as QWEN_HUB_IDS
from magvla_model.backbones.qwen import QwenVLBackbone
from magvla_model.config import BackboneConfig


def weights_source(config: BackboneConfig) -> tuple[str, str | None] | None:
    """(where a hub backbone's weights come from, its published hub id); None for the tiny, offline ones."""
    if config.tiny:
        return None
    hub_id = {**QWEN_HUB_IDS, **GEMMA_HUB_IDS, **MINICPM_HUB_IDS}.get(config.name)
    source = config.model_id or hub_id
    return None if source is None else (source, hub_id)


def build_backbone(config: BackboneConfig) -> Any:
    """The backbone registered for ``config.name`` (each backbone module registers its names)."""
    return BACKBONE_CLASSES[config.name](config)


__all__ = [
    "BACKBONE_CLASSES",
    "GemmaVLBackbone",
    "MiniCPMVBackbone",
    "QwenVLBackbone",
    "build_backbone",
    "weights_source",
]
