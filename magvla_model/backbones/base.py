"""What every backbone shares: the offline tokenizer, LM-only LoRA, per-frame feature batching, left padding."""

from __future__ import annotations

import hashlib
from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from magvla_data.errors import BadInput
from magvla_model.config import LoRAConfig

# adapter weights in PEFT's own files are named from the full model (``*ForConditionalGeneration``) that
# ``PeftModel.from_pretrained(base, path)`` wraps; magvla injects them into its ``.model``
PEFT_PREFIX = "base_model.model.model."


def peft_lora_config(lora: LoRAConfig, base_model: str | None = None) -> Any:
    """PEFT's LoraConfig for magvla's: the language model's projections only.

    The vision towers have projections of the same names (Qwen's vision MLP, SigLIP's attention), so the targets
    are a regex anchored on ``language_model`` (it matches the module names of the full model and of its ``.model``).
    """
    from peft import LoraConfig

    targets = "|".join(lora.targets)
    return LoraConfig(
        r=lora.r,
        lora_alpha=lora.alpha,
        lora_dropout=lora.dropout,
        target_modules=rf".*language_model.*\.({targets})",
        base_model_name_or_path=base_model,
    )


def lora_language_model(vlm: nn.Module, lora: LoRAConfig) -> nn.Module:
    """Inject LoRA adapters into the language model's projections only (``peft_lora_config``)."""
    from peft import inject_adapter_in_model

    return inject_adapter_in_model(peft_lora_config(lora), vlm)


def weights_dir(source: str) -> Path | None:
    """The local folder of a model id or path (a hub id: its snapshot in the local cache, never a download)."""
    path = Path(source)
    if path.is_dir():
        return path
    try:
        from huggingface_hub import snapshot_download

        return Path(snapshot_download(source, local_files_only=True))
    except Exception:  # noqa: BLE001 - not cached (or not a hub id): there is nothing local to fingerprint
        return None


def weights_fingerprint(folder: Path, blocks: int = 64, block_bytes: int = 65536) -> str:
    """A fingerprint of the base weights in ``folder``: sha256 over each weight file's name, size, safetensors
    header and ``blocks`` slices spread over its data (cheap on a 15 GB checkpoint, different for other weights)."""
    h = hashlib.sha256()
    files = sorted(folder.glob("*.safetensors")) or sorted(folder.glob("*.bin"))
    for f in files:
        size = f.stat().st_size
        h.update(f"{f.name}:{size}".encode())
        with open(f, "rb") as fh:
            head = fh.read(8)
            header_len = int.from_bytes(head, "little") if f.suffix == ".safetensors" and len(head) == 8 else 0
            h.update(head + fh.read(min(header_len, 100_000_000)))
            for k in range(blocks):
                fh.seek(size * k // blocks)
                h.update(fh.read(block_bytes))
    return h.hexdigest()[:32]


def base_weights(source: str) -> dict[str, str | None]:
    """What a run records of the base model it was trained on: the id / path and the weights' fingerprint."""
    folder = weights_dir(source)
    return {"model_id": source, "fingerprint": weights_fingerprint(folder) if folder is not None else None}


class WeightsMissing(BadInput):
    """A hub backbone whose weights are not on this machine; the message says what to download."""


def from_pretrained(loader: Any, source: str, **kwargs: Any) -> Any:
    """``loader.from_pretrained(source, **kwargs)``, or WeightsMissing in one line when the weights are not here.

    A hub id that is neither a local folder nor in the local Hugging Face cache is refused at once, without a
    network attempt (no hang on an offline machine, no surprise 15 GB download), unless ``HF_HUB_OFFLINE=0`` is set
    explicitly to let transformers download it.

    Nothing in the folder runs: remote code stays off, and a model's weights load from safetensors only (a
    ``pytorch_model.bin`` is a pickle, which can run code; it is refused, not read).
    """
    from transformers.utils import logging as hf_logging

    hf_logging.disable_progress_bar()  # "Loading weights" bars are noise on magvla's stderr
    require_weights(source)
    how = f"download it where there is network (`hf download {source} --local-dir DIR`) and pass --model-id DIR"
    try:
        return loader.from_pretrained(source, **({"trust_remote_code": False} | kwargs))
    except OSError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise WeightsMissing(f"{source}: cannot load the weights ({first[:160]}); {how}") from None


def require_weights(source: str, hub_id: str | None = None) -> None:
    """WeightsMissing (one line: what to download, where to point --model-id) unless ``source`` is here.

    Here means a local folder or the local Hugging Face cache; ``HF_HUB_OFFLINE=0`` set explicitly lets
    transformers download a hub id instead. ``hub_id`` names the published weights when ``source`` is a path.
    """
    import os

    if os.environ.get("HF_HUB_OFFLINE", "").lower() in ("0", "false", "no") or weights_dir(source) is not None:
        return
    if source.startswith(("/", ".", "~")) or source.count("/") != 1:  # a path, not an ORG/NAME hub id
        raise WeightsMissing(
            f"{source}: the weights are not on this machine (no such folder); download them there with "
            f"`hf download {hub_id or 'ORG/NAME'} --local-dir {source}`"
        )
    raise WeightsMissing(
        f"{source}: the weights are not on this machine; download them where there is network "
        f"(`hf download {source} --local-dir DIR`) and pass --model-id DIR (or set HF_HUB_OFFLINE=0 to download here)"
    )


BACKBONE_CLASSES: dict[str, type[FrameBackbone]] = {}


class CpuFp32Conv2d(nn.Conv2d):
    """A ``Conv2d`` that computes in float32 when a bf16 / fp16 input is on the CPU, and casts the result back.

    PyTorch's CPU kernel for a half-precision convolution is a slow fallback on wide images such as a SigLIP patch
    embedding (kernel = stride = 14) of MiniCPM-V's packed row of patches; in float32 it is many times faster
    (``benchmarks/cpu_conv.py``, docs/benchmarks.md "bf16 patch embeddings on the CPU"), and the outputs differ by
    at most one bf16 step. The weights stay as they are; on a GPU nothing changes.
    """

    def _conv_forward(self, input: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        if input.device.type == "cpu" and input.dtype in (torch.bfloat16, torch.float16):
            fp32_bias = None if bias is None else bias.float()
            return super()._conv_forward(input.float(), weight.float(), fp32_bias).to(input.dtype)
        return super()._conv_forward(input, weight, bias)


def fp32_convolutions_on_cpu(module: nn.Module) -> None:
    """Every plain ``Conv2d`` of ``module`` made a ``CpuFp32Conv2d`` (same parameters and state dict)."""
    for child in module.modules():
        if type(child) is nn.Conv2d:
            child.__class__ = CpuFp32Conv2d


def register_backbone(*names: str) -> Any:
    """Class decorator: ``build_backbone`` makes this class for each of ``names`` (``BackboneConfig.name``)."""

    def register(cls: type[FrameBackbone]) -> type[FrameBackbone]:
        for name in names:
            if name in BACKBONE_CLASSES:
                raise ValueError(f"backbone {name!r} is registered twice")
            BACKBONE_CLASSES[name] = cls
        return cls

    return register


class FrameBackbone(nn.Module, ABC):
    """Base of the backbones: subclasses call ``_load`` and implement ``encode_frames`` and ``forward``; the window
    batching and the shared set-up (hub loading, bf16, freezing, LM-only LoRA, the processor) live here."""

    def _load(
        self,
        config: Any,
        tiny: Callable[[], tuple[Any, Any]],
        hub_ids: dict[str, str],
        model_class: str,
        prebuilt: tuple[Any, Any] | None = None,
        **processor_kwargs: Any,
    ) -> Any:
        """The one set-up of every backbone; returns the full model.

        ``tiny()`` gives (model, processor) of the ``*-tiny`` variant (random, from a config, offline); any other
        name loads ``config.model_id`` or its published hub id (``hub_ids``) with ``model_class`` and its
        ``AutoProcessor`` (``processor_kwargs``); ``prebuilt`` = (model, processor) is a model built elsewhere.
        Then: the multimodal model without its LM head, bf16 if asked, frozen, LoRA in the language model only,
        the processor kept for saving.
        """
        self.config = config
        if prebuilt is not None:
            full, processor = prebuilt
        elif config.tiny:
            full, processor = tiny()
        else:
            import transformers

            source = config.model_id or hub_ids[config.name]
            self.source = source
            processor = from_pretrained(transformers.AutoProcessor, source, **processor_kwargs)
            dtype = torch.bfloat16 if config.bf16 else torch.float32
            full = from_pretrained(getattr(transformers, model_class), source, dtype=dtype, use_safetensors=True)
        self.processor = processor
        self.tokenizer, self.image_processor = processor.tokenizer, processor.image_processor
        self.vlm = full.model  # hidden states only: the LM head (150k+ vocabulary) is left out
        if config.bf16:
            self.vlm.to(torch.bfloat16)
            fp32_convolutions_on_cpu(self.vlm)  # the vision towers' patch embeddings: see CpuFp32Conv2d
        self.hidden_size = int(full.config.text_config.hidden_size)
        self.vlm.requires_grad_(False)
        self.lora_enabled = config.lora is not None
        if config.lora is not None:
            self.vlm = lora_language_model(self.vlm, config.lora)
        return full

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
