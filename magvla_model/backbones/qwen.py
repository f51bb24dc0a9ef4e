"""Qwen2.5-VL (3B / 7B from the hub or a local path; ``tiny``: random, from a config, offline).

    frames (B, T, H, W, 3) uint8 ──► processor: one <|vision_start|><|image_pad|><|vision_end|> per frame + prompt
       ├─ vision tower (frozen) per frame ─► (tokens_f, D) each  ◄── or from the frame-feature cache
       └─ language model (LoRA) with 3-D M-RoPE positions ─► hidden (B, L, D), mask (B, L)

Frames are passed as separate images (not as a video), so each frame's vision features depend on that frame
alone: a frame encoded once can be reused by every later window that contains it (``encode_frames`` + the
``frame_features`` argument), with identical results.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from magvla_model.backbones.base import FrameBackbone, register_backbone
from magvla_model.backbones.tiny import byte_tokenizer
from magvla_model.config import BackboneConfig
from magvla_model.preprocess import to_model_input

HUB_IDS = {"qwen2.5-vl-3b": "Qwen/Qwen2.5-VL-3B-Instruct", "qwen2.5-vl-7b": "Qwen/Qwen2.5-VL-7B-Instruct"}
SPECIAL_TOKENS = [
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|image_pad|>",
    "<|video_pad|>",
]


def tiny_processor(image_size: int) -> Any:
    """A byte-level tokenizer + image processor that needs no files from a hub."""
    from transformers import Qwen2_5_VLProcessor, Qwen2VLImageProcessor
    from transformers.models.qwen2_vl.video_processing_qwen2_vl import Qwen2VLVideoProcessor

    tokenizer = byte_tokenizer(SPECIAL_TOKENS)
    pixels = image_size * image_size
    image_processor = Qwen2VLImageProcessor(min_pixels=pixels, max_pixels=pixels)
    return Qwen2_5_VLProcessor(
        image_processor=image_processor, tokenizer=tokenizer, video_processor=Qwen2VLVideoProcessor()
    )


def tiny_model(
    processor: Any, hidden: int = 64, layers: int = 2, vision_hidden: int = 32, vision_depth: int = 2
) -> Any:
    """A randomly initialised Qwen2.5-VL of the real architecture, small enough for a CPU."""
    from transformers import Qwen2_5_VLConfig, Qwen2_5_VLForConditionalGeneration

    tok = processor.tokenizer
    ids = {t: tok.convert_tokens_to_ids(t) for t in SPECIAL_TOKENS}
    head_dim = hidden // 4
    quarter = head_dim // 2
    mrope = [quarter // 4, (quarter - quarter // 4) // 2, quarter - quarter // 4 - (quarter - quarter // 4) // 2]
    config = Qwen2_5_VLConfig(
        text_config={
            "vocab_size": len(tok),
            "hidden_size": hidden,
            "intermediate_size": 2 * hidden,
            "num_hidden_layers": layers,
            "num_attention_heads": 4,
            "num_key_value_heads": 2,
            "rope_parameters": {"rope_type": "default", "rope_theta": 1e6, "mrope_section": mrope},
            "bos_token_id": ids["<|endoftext|>"],
            "eos_token_id": ids["<|im_end|>"],
            "pad_token_id": ids["<|endoftext|>"],
        },
        vision_config={
            "depth": vision_depth,
            "hidden_size": vision_hidden,
            "num_heads": 4,
            "out_hidden_size": hidden,
            "intermediate_size": 2 * vision_hidden,
            "patch_size": 14,
            "spatial_merge_size": 2,
            "temporal_patch_size": 2,
            "window_size": 112,
            "fullatt_block_indexes": [vision_depth - 1],
        },
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
    )
    torch.manual_seed(0)
    return Qwen2_5_VLForConditionalGeneration(config)


QWEN25_VL_7B = {
    # the published Qwen2.5-VL-7B-Instruct architecture (config.json), for benchmarks with random weights
    "text": {
        "hidden_size": 3584,
        "intermediate_size": 18944,
        "num_hidden_layers": 28,
        "num_attention_heads": 28,
        "num_key_value_heads": 4,
        "vocab_size": 152064,
        "mrope_section": [16, 24, 24],
    },
    "vision": {
        "depth": 32,
        "hidden_size": 1280,
        "num_heads": 16,
        "intermediate_size": 3420,
        "out_hidden_size": 3584,
        "fullatt_block_indexes": [7, 15, 23, 31],
    },
}


def qwen25_vl_7b_config(processor: Any) -> Any:
    """The real 7B configuration (random weights when instantiated): for latency measurements on a GPU."""
    from transformers import Qwen2_5_VLConfig

    tok = processor.tokenizer
    ids = {t: tok.convert_tokens_to_ids(t) for t in SPECIAL_TOKENS}
    t, v = QWEN25_VL_7B["text"], QWEN25_VL_7B["vision"]
    return Qwen2_5_VLConfig(
        text_config={k: t[k] for k in t if k != "mrope_section"}
        | {
            "rope_parameters": {"rope_type": "default", "rope_theta": 1e6, "mrope_section": t["mrope_section"]},
            "rms_norm_eps": 1e-6,
        },
        vision_config=v | {"patch_size": 14, "spatial_merge_size": 2, "temporal_patch_size": 2, "window_size": 112},
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
    )


@register_backbone("qwen2.5-vl-tiny", *HUB_IDS)
class QwenVLBackbone(FrameBackbone):
    """Qwen2.5-VL as a Mag-VLA backbone."""

    def __init__(
        self, config: BackboneConfig, tiny_size: dict[str, int] | None = None, prebuilt: tuple[Any, Any] | None = None
    ) -> None:
        """``tiny_size`` sizes the tiny model; ``prebuilt`` = (processor, model) uses a model built elsewhere
        (e.g. the real 7B architecture with random weights for a latency benchmark)."""
        super().__init__()

        def tiny() -> tuple[Any, Any]:
            processor = tiny_processor(config.image_size)
            return tiny_model(processor, **(tiny_size or {})), processor

        pixels = config.image_size * config.image_size
        self._load(
            config,
            tiny,
            HUB_IDS,
            "Qwen2_5_VLForConditionalGeneration",
            prebuilt=None if prebuilt is None else (prebuilt[1], prebuilt[0]),
            min_pixels=pixels,
            max_pixels=pixels,
        )
        tok = self.processor.tokenizer
        self._frame_text = "<|vision_start|><|image_pad|><|vision_end|>"
        self._pad_id = tok.convert_tokens_to_ids("<|endoftext|>")

    # -- inputs ----------------------------------------------------------------------------------------------
    def _resize(self, frames: np.ndarray) -> list[np.ndarray]:
        return [to_model_input(f, self.config.image_size) for f in frames]

    def pixel_inputs(self, frames: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """(pixel_values, image_grid_thw) of N frames (N, H, W, 3) uint8, each frame its own image."""
        out = self.processor.image_processor(images=self._resize(frames), return_tensors="pt")
        return out["pixel_values"], out["image_grid_thw"]

    def text_inputs(self, prompts: list[str], frames_per_sample: int, grid_thw: torch.Tensor) -> dict[str, Any]:
        """input_ids / attention_mask / mm_token_type_ids with the image placeholders expanded."""
        tokens_per_frame = int(grid_thw[0].prod()) // 4
        tok = self.processor.tokenizer
        pad = self._frame_text.replace("<|image_pad|>", "<|image_pad|>" * tokens_per_frame)
        texts = [pad * frames_per_sample + p for p in prompts]
        enc = tok(texts, return_tensors="pt", padding=True, padding_side="left")
        image_id = tok.convert_tokens_to_ids("<|image_pad|>")
        enc["mm_token_type_ids"] = (enc["input_ids"] == image_id).to(torch.int32)
        return dict(enc)

    # -- encoding --------------------------------------------------------------------------------------------
    def encode_frames(self, frames: np.ndarray) -> list[torch.Tensor]:
        """Vision features of each frame (tokens_per_frame, D), computed independently per frame."""
        pixel_values, grid = self.pixel_inputs(frames)
        with torch.no_grad():
            out = self.vlm.get_image_features(
                pixel_values.to(self.device, self._dtype()), grid.to(self.device), return_dict=True
            )
        return list(out.pooler_output)

    def _dtype(self) -> torch.dtype:
        return next(self.vlm.visual.parameters()).dtype

    def forward(
        self, frames: np.ndarray | None, prompts: list[str], frame_features: list[list[torch.Tensor]] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Hidden states (B, L, D) and the mask (B, L) for frames (B, T, H, W, 3) uint8 or their features."""
        frame_features = self.window_features(frames, frame_features)
        b, t = len(frame_features), len(frame_features[0])
        tokens = frame_features[0][0].shape[0]
        side = int(round((tokens * 4) ** 0.5))
        grid = torch.tensor([[1, side, side]] * (b * t))
        enc = self.text_inputs(prompts, t, grid)
        pooled = tuple(f for sample in frame_features for f in sample)
        from transformers.modeling_outputs import BaseModelOutputWithPooling

        dev = self.device
        out = self.vlm(
            input_ids=enc["input_ids"].to(dev),
            attention_mask=enc["attention_mask"].to(dev),
            mm_token_type_ids=enc["mm_token_type_ids"].to(dev),
            image_grid_thw=grid.to(dev),
            # a per-image tuple, as get_image_features returns it (the type hint says Tensor)
            mm_encoder_outputs={"image": BaseModelOutputWithPooling(pooler_output=pooled)},  # type: ignore[arg-type]
        )
        return out.last_hidden_state, enc["attention_mask"].to(dev).bool()
