"""``magvla export``: a trained policy as standard artifacts.

    RUN/policy ──► OUT (default): the policy folder as it is — its LoRA adapter in PEFT's own format
                   (adapter_config.json + adapter_model.safetensors), which ``PeftModel.from_pretrained(base, OUT)``
                   loads over the base model it was trained on (base.json names it)
               ──► OUT (--merged): OUT/backbone, the base model with the adapter merged in (``merge_and_unload``),
                   saved with ``save_pretrained`` together with its processor (any transformers tool loads it), and
                   beside it the policy (config without LoRA, pointing at ``backbone``; stats; heads), which
                   ``MagVLAPolicy.from_pretrained(OUT)`` reloads to the same outputs.

The output appears complete or not at all (built beside OUT and renamed).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, replace
from pathlib import Path
from typing import TYPE_CHECKING

from magvla_data.atomic import OutputLock, partial_path, remove_stale_partials
from magvla_data.errors import BadInput, as_environment_error

if TYPE_CHECKING:
    from magvla_model.config import PolicyConfig


class ExportError(BadInput):
    """A run that cannot be exported as asked; the message names it and the cause."""


def export_policy(policy_folder: Path, out: Path, merged: bool = False) -> Path:
    """Write ``out`` from the saved policy in ``policy_folder``; returns ``out``."""

    src, out = Path(policy_folder), Path(out)
    if not out.parent.is_dir():
        raise ExportError(f"{out.parent}: directory does not exist")
    with OutputLock(out, "magvla export"):  # one writer: a second export into OUT is refused, naming this one
        if out.exists():
            raise ExportError(f"{out}: already exists; choose a new folder")
        return _export_locked(src, out, merged)


def _export_locked(src: Path, out: Path, merged: bool) -> Path:
    from magvla_model.policy import MagVLAPolicy

    config = _check_files(src)
    remove_stale_partials(out)
    tmp = partial_path(out)
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        if not merged:
            shutil.copytree(src, tmp)
        else:
            source = config.backbone.model_id
            if config.backbone.tiny or config.backbone.lora is None:
                raise ExportError(
                    f"{src}: --merged needs a policy with LoRA on a hub backbone (this one is "
                    f"{config.backbone.name}{' without LoRA' if config.backbone.lora is None else ''})"
                )
            policy = MagVLAPolicy.from_pretrained(src)
            _write_merged(policy, src, tmp, source)
        os.replace(tmp, out)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        refused = as_environment_error(exc, out)
        if refused is not None:
            raise refused from exc
        raise
    return out


def _check_files(src: Path) -> PolicyConfig:
    """The policy's config, after checking that the folder is whole (``MagVLAPolicy.check_saved``: every weights
    file it needs there and not cut short), so that an export never just copies damage; the base weights need not
    be on this machine for a plain export (``export_policy`` loads them for a merged one)."""
    from magvla_model.policy import MagVLAPolicy

    try:
        return MagVLAPolicy.check_saved(src, base=False)
    except ValueError as exc:
        raise ExportError(str(exc)) from None


def _write_merged(policy: object, src: Path, tmp: Path, source: str | None) -> None:
    from peft import PeftModel
    from safetensors.torch import save_file
    from transformers import AutoModelForImageTextToText
    from transformers.utils import logging as hf_logging

    hf_logging.disable_progress_bar()

    from magvla_model.backbones.base import base_weights

    backbone = policy.backbone  # type: ignore[attr-defined]
    full = AutoModelForImageTextToText.from_pretrained(backbone.source, use_safetensors=True, trust_remote_code=False)
    merged = PeftModel.from_pretrained(full, str(src)).merge_and_unload()
    tmp.mkdir(parents=True)
    merged.save_pretrained(tmp / "backbone")
    backbone.processor.save_pretrained(str(tmp / "backbone"))
    cfg = policy.config  # type: ignore[attr-defined]
    plain = replace(cfg, backbone=replace(cfg.backbone, lora=None, model_id="backbone"))
    (tmp / "config.json").write_text(json.dumps(asdict(plain), indent=1))
    shutil.copy(src / "stats.json", tmp / "stats.json")
    heads = {k: v.detach().contiguous() for k, v in policy.state_dict().items() if not k.startswith("backbone.")}  # type: ignore[attr-defined]
    save_file(heads, str(tmp / "heads.safetensors"))
    base = base_weights(str(tmp / "backbone"))
    (tmp / "base.json").write_text(json.dumps({"model_id": "backbone", "fingerprint": base["fingerprint"]}))
    (tmp / "merged_from.json").write_text(json.dumps({"policy": str(src), "base_model": source}, indent=1))
    backbone.processor.save_pretrained(str(tmp / "processor"))
