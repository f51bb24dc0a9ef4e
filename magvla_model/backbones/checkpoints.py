"""Tiny checkpoints in the standard Hugging Face layout, for running the hub code path offline.

``write_tiny_checkpoint(family, out)`` saves a randomly initialised model of the family's real architecture with
the real class's ``save_pretrained``, and a processor (tokenizer + image processor) with its own, so that
``AutoModelForImageTextToText.from_pretrained(out)`` and ``AutoProcessor.from_pretrained(out)`` load it with plain
transformers, and ``magvla train --preset <hub preset> --model-id out`` runs exactly the code path of the 7B.
``benchmarks/tiny_checkpoint.py`` is the command line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from magvla_data.errors import BadInput

FAMILIES = ("qwen2.5-vl", "gemma-3", "minicpm-v")
PRESET_OF = {"qwen2.5-vl": "magvla-7b", "gemma-3": "gemma3-4b", "minicpm-v": "minicpm-v"}


def _named_tokenizer(specials: list[str], named: dict[str, str]) -> Any:
    """The offline byte-level tokenizer, with the named special tokens (``tokenizer.boi_token`` ...) processors use."""
    from transformers import Qwen2Tokenizer
    from transformers.convert_slow_tokenizer import bytes_to_unicode

    vocab = {c: i for i, c in enumerate(bytes_to_unicode().values())}
    tokenizer = Qwen2Tokenizer(vocab=vocab, merges=[], extra_special_tokens=named)
    tokenizer.add_tokens([*specials, *[t for t in named.values() if t not in specials]], special_tokens=True)
    return tokenizer


def tiny_parts(family: str, image_size: int = 112) -> tuple[Any, Any]:
    """(model, processor) of ``family``: random weights, the real classes, nothing from a hub."""
    if family == "qwen2.5-vl":
        from magvla_model.backbones.qwen import tiny_model, tiny_processor

        processor = tiny_processor(image_size)
        return tiny_model(processor), processor
    if family == "gemma-3":
        from transformers import Gemma3Processor

        from magvla_model.backbones.gemma import SPECIAL_TOKENS, tiny_gemma

        named = {"boi_token": "<start_of_image>", "eoi_token": "<end_of_image>", "image_token": "<image_soft_token>"}
        tokenizer = _named_tokenizer(SPECIAL_TOKENS, named)
        model, saved = tiny_gemma(image_size, tokenizer=tokenizer)
        image_processor = saved.image_processor
        processor = Gemma3Processor(
            image_processor=image_processor, tokenizer=tokenizer, image_seq_length=model.config.mm_tokens_per_image
        )
        return model, processor
    if family == "minicpm-v":
        from transformers.models.minicpmv4_6.processing_minicpmv4_6 import MiniCPMV4_6Processor
        from transformers.models.minicpmv4_6.video_processing_minicpmv4_6 import MiniCPMV4_6VideoProcessor

        from magvla_model.backbones.minicpm import SPECIAL_TOKENS, tiny_minicpm

        named = {
            "image_token": "<|image_pad|>",
            "video_token": "<|video_pad|>",
            "image_start_token": "<image>",
            "image_end_token": "</image>",
            "slice_start_token": "<slice>",
            "slice_end_token": "</slice>",
            "image_id_start_token": "<image_id>",
            "image_id_end_token": "</image_id>",
        }
        tokenizer = _named_tokenizer(SPECIAL_TOKENS, named)
        model, saved = tiny_minicpm(image_size, tokenizer=tokenizer)
        image_processor = saved.image_processor
        video = MiniCPMV4_6VideoProcessor()
        processor = MiniCPMV4_6Processor(image_processor=image_processor, video_processor=video, tokenizer=tokenizer)
        return model, processor
    raise BadInput(f"unknown family {family!r}; choose one of {', '.join(FAMILIES)}")


def write_tiny_checkpoint(family: str, out: Path, image_size: int = 112) -> Path:
    """Save a tiny ``family`` model and its processor to ``out`` (created); returns ``out``."""
    model, processor = tiny_parts(family, image_size)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(out)
    processor.save_pretrained(out)
    return out
