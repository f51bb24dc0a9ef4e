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

from magvla_data.atomic import partial_path, remove_stale_partials


class ExportError(ValueError):
    """A run that cannot be exported as asked; the message names it and the cause."""


def export_policy(policy_folder: Path, out: Path, merged: bool = False) -> Path:
    """Write ``out`` from the saved policy in ``policy_folder``; returns ``out``."""
    from magvla_model.policy import MagVLAPolicy

    src, out = Path(policy_folder), Path(out)
    if out.exists():
        raise ExportError(f"{out}: already exists; choose a new folder")
    if not out.parent.is_dir():
        raise ExportError(f"{out.parent}: directory does not exist")
    config = _check_files(src)
    remove_stale_partials(out)
    tmp = partial_path(out)
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        if not merged:
            shutil.copytree(src, tmp)
        else:
            source = config["backbone"].get("model_id")
            if config["backbone"]["name"].endswith("-tiny") or config["backbone"].get("lora") is None:
                raise ExportError(
                    f"{src}: --merged needs a policy with LoRA on a hub backbone (this one is "
                    f"{config['backbone']['name']}{' without LoRA' if config['backbone'].get('lora') is None else ''})"
                )
            policy = MagVLAPolicy.from_pretrained(src)
            _write_merged(policy, src, tmp, source)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _check_files(src: Path) -> dict:
    """The policy's config, after checking that every file an export copies is whole (not just copying damage)."""
    from safetensors import safe_open

    try:
        config = json.loads((src / "config.json").read_text())
        json.loads((src / "stats.json").read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ExportError(f"{src}: config.json or stats.json missing or damaged ({exc})") from None
    for f in sorted(src.glob("*.safetensors")):
        try:
            with safe_open(str(f), "pt") as handle:
                for key in handle.keys():  # noqa: SIM118 - safe_open has no __iter__
                    handle.get_slice(key)
        except Exception as exc:  # noqa: BLE001 - safetensors raises its own error types
            raise ExportError(f"{f}: damaged or cut short ({str(exc).splitlines()[0]})") from None
    return config


def _write_merged(policy: object, src: Path, tmp: Path, source: str | None) -> None:
    from peft import PeftModel
    from safetensors.torch import save_file
    from transformers import AutoModelForImageTextToText
    from transformers.utils import logging as hf_logging

    hf_logging.disable_progress_bar()

    from magvla_model.backbones.base import base_weights

    backbone = policy.backbone  # type: ignore[attr-defined]
    full = AutoModelForImageTextToText.from_pretrained(backbone.source)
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
