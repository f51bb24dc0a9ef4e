"""What the tiny backbones share: random models of the real architectures, built from configs, offline.

``*-tiny`` backbones (``qwen2.5-vl-tiny``, ``gemma3-tiny``, ``minicpm-v-tiny``) are what the tests and CI train;
``checkpoints.py`` saves them in the hub's own format to test the hub path. Nothing here downloads anything.
"""

from __future__ import annotations

from typing import Any


def byte_tokenizer(special_tokens: list[str]) -> Any:
    """A byte-level BPE tokenizer with no merges (256 byte tokens + the specials): no files from a hub."""
    from transformers import Qwen2Tokenizer
    from transformers.convert_slow_tokenizer import bytes_to_unicode

    vocab = {c: i for i, c in enumerate(bytes_to_unicode().values())}
    tokenizer = Qwen2Tokenizer(vocab=vocab, merges=[])
    tokenizer.add_tokens(special_tokens, special_tokens=True)
    return tokenizer


def tiny_text_config(vocab_size: int, **fields: Any) -> dict[str, Any]:
    """The language model of a tiny test backbone (2 layers, hidden 64, GQA 4/2 heads of 16), plus ``fields``."""
    return {
        "vocab_size": vocab_size,
        "hidden_size": 64,
        "intermediate_size": 128,
        "num_hidden_layers": 2,
        "num_attention_heads": 4,
        "num_key_value_heads": 2,
        "head_dim": 16,
    } | fields


def tiny_vision_config(image_size: int) -> dict[str, Any]:
    """The SigLIP-style vision tower of a tiny test backbone (2 layers, hidden 32, 14 px patches)."""
    return {
        "hidden_size": 32,
        "intermediate_size": 64,
        "num_hidden_layers": 2,
        "num_attention_heads": 4,
        "image_size": image_size,
        "patch_size": 14,
    }


class SavedProcessor:
    """A tokenizer and an image processor saved together, like an HF processor."""

    def __init__(self, tokenizer: Any, image_processor: Any) -> None:
        self.tokenizer, self.image_processor = tokenizer, image_processor

    def save_pretrained(self, directory: str) -> None:
        self.tokenizer.save_pretrained(directory)
        self.image_processor.save_pretrained(directory)
