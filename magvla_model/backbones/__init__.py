"""Vision-language backbones: a batch of frame histories + prompts -> hidden states (B, L, D) and a mask."""

from magvla_model.backbones.qwen import QwenVLBackbone, build_backbone

__all__ = ["QwenVLBackbone", "build_backbone"]
