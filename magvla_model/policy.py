"""The Mag-VLA policy.

    frames (B, 4, H, W, 3) + prompt ──► backbone (LoRA) ──► H (B, L, D), mask
    state s_t (B, 4) ──normalise──► state token e_s ──► H~ = [H; e_s]                      (B, L+1, D)
    H~, s_t, state history (B, W, 4) ──► phase head ──► logits (B, 2) ──► phase token z      (B, 1, D)
    (with PolicyConfig.motion_token, not in the paper: H~ = [H; e_s; e_m], e_m from the last W-1 state steps)
    memory = [z; H~] ──► action head (ACT by default) ──► chunk (B, 5, 4), normalised ──► ticks

Training: SmoothL1(beta 1) on the normalised chunk (ACT, MLP) or the generative head's own objective
(diffusion: noise MSE; flow: velocity MSE), + lambda_phase * CE(phase logits, phase).
The phase token during training is the ground truth with probability ``teacher_forcing`` and the predicted phase
otherwise (per sample): the ground truth gives the decoder a clean signal early on, the predicted phase makes it
robust to the head's mistakes, which is what it sees at inference.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from torch import nn

from magvla_data.errors import BadInput
from magvla_model.backbones import build_backbone
from magvla_model.config import BackboneConfig, HeadConfig, LoRAConfig, PhaseHeadConfig, PolicyConfig
from magvla_model.heads.action import build_head
from magvla_model.heads.phase import PhaseHead, StateToken
from magvla_model.lerobot_files import LEROBOT_TYPE, write_processors


@dataclass
class NormStats:
    """Mean / std of states and actions (ticks), and the states' range, from the train split only (runs saved
    before the range was kept have None there)."""

    state_mean: list[float]
    state_std: list[float]
    action_mean: list[float]
    action_std: list[float]
    state_min: list[float] | None = None
    state_max: list[float] | None = None

    @staticmethod
    def identity(dim: int = 4) -> NormStats:
        return NormStats([0.0] * dim, [1.0] * dim, [0.0] * dim, [1.0] * dim)


class MagVLAPolicy(nn.Module):
    def __init__(self, config: PolicyConfig, stats: NormStats | None = None, backbone: Any = None) -> None:
        super().__init__()
        self.config = config
        self.backbone = backbone or build_backbone(config.backbone)
        d = self.backbone.hidden_size
        self.state_token = StateToken(config.state_dim, d)
        self.phase_head = PhaseHead(config.phase, d, config.state_dim)
        steps = (config.phase.motion_window - 1) * config.state_dim
        self.motion_token = nn.Linear(steps, d) if config.motion_token else None
        self.head = build_head(config.head, d)
        stats = stats or NormStats.identity(config.state_dim)
        self.stats = stats
        self.state_mean: torch.Tensor
        self.state_std: torch.Tensor
        self.action_mean: torch.Tensor
        self.action_std: torch.Tensor
        for name in ("state_mean", "state_std", "action_mean", "action_std"):
            self.register_buffer(name, torch.tensor(getattr(stats, name), dtype=torch.float32), persistent=False)

    # -- normalisation ---------------------------------------------------------------------------------------
    def norm_state(self, s: torch.Tensor) -> torch.Tensor:
        return (s - self.state_mean) / self.state_std

    def norm_action(self, a: torch.Tensor) -> torch.Tensor:
        return (a - self.action_mean) / self.action_std

    def denorm_action(self, a: torch.Tensor) -> torch.Tensor:
        return a * self.action_std + self.action_mean

    # -- memory ----------------------------------------------------------------------------------------------
    def encode(
        self,
        frames: np.ndarray | None,
        prompts: list[str],
        state: torch.Tensor,
        history: torch.Tensor,
        frame_features: list[list[torch.Tensor]] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(conditioned memory H~ (B, L+1, D) float32, its mask (B, L+1), phase logits (B, 2)); L+2 with the
        motion token."""
        frames_given = (
            len(frame_features[0]) if frame_features is not None else (frames.shape[1] if frames is not None else 0)
        )
        if frames_given != self.config.backbone.history:
            raise BadInput(
                f"the policy takes {self.config.backbone.history}-frame histories, got {frames_given} frames"
            )
        if history.shape[1] != self.config.phase.motion_window:
            raise BadInput(
                f"the phase head takes {self.config.phase.motion_window} past states, got {history.shape[1]}"
            )
        hidden, mask = self.backbone(frames, prompts, frame_features)
        hidden = hidden.float()
        s = self.norm_state(state)
        h = torch.cat([hidden, self.state_token(s)], dim=1)  # (B, L+1, D)
        m = torch.cat([mask, torch.ones_like(mask[:, :1])], dim=1)
        if self.motion_token is not None:  # the last W-1 displacements, normalised like the actions they were
            steps = self.norm_action(history[:, 1:] - history[:, :-1]).flatten(1)  # (B, (W-1)*4)
            h = torch.cat([h, self.motion_token(steps.to(h.dtype)).unsqueeze(1)], dim=1)  # (B, L+2, D)
            kept = torch.ones_like(m[:, :1])
            if self.training and self.config.motion_token_dropout > 0:  # masked out of the memory, per sample
                kept = (torch.rand(kept.shape, device=kept.device) >= self.config.motion_token_dropout).to(m.dtype)
            m = torch.cat([m, kept], dim=1)
        logits = self.phase_head(h, m, s, self.norm_state(history))
        return h, m, logits

    def _with_phase(self, h: torch.Tensor, m: torch.Tensor, phase: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        memory = torch.cat([self.phase_head.token(phase), h], dim=1)  # (B, L+2, D)
        return memory, torch.cat([torch.ones_like(m[:, :1]), m], dim=1)

    # -- training --------------------------------------------------------------------------------------------
    def forward(self, batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        """Losses for a batch: frames or frame_features, prompts, state (B, 4), state_history (B, W, 4),
        actions (B, K, 4) in ticks, phase (B,)."""
        h, m, logits = self.encode(
            batch.get("frames"), batch["prompts"], batch["state"], batch["state_history"], batch.get("frame_features")
        )
        phase = batch["phase"].long()
        predicted = logits.argmax(-1)
        use_gt = torch.rand(phase.shape, device=phase.device) < self.config.phase.teacher_forcing
        chosen = torch.where(use_gt, phase, predicted) if self.training else predicted
        memory, mask = self._with_phase(h, m, chosen)
        action_loss = self.head.loss(memory, mask, self.norm_action(batch["actions"]), self.config.smooth_l1_beta)
        phase_loss = F.cross_entropy(logits, phase)
        return {
            "loss": action_loss + self.config.phase.loss_weight * phase_loss,
            "action_loss": action_loss,
            "phase_loss": phase_loss,
            "phase_logits": logits,
        }

    @torch.no_grad()
    def predict(
        self,
        frames: np.ndarray | None,
        prompts: list[str],
        state: torch.Tensor,
        history: torch.Tensor,
        frame_features: list[list[torch.Tensor]] | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(action chunk (B, K, 4) in ticks, phase probabilities (B, 2))."""
        h, m, logits = self.encode(frames, prompts, state, history, frame_features)
        memory, mask = self._with_phase(h, m, logits.argmax(-1))
        chunk = self.head.sample(memory, mask, generator)
        return self.denorm_action(chunk), logits.softmax(-1)

    # -- parameters ------------------------------------------------------------------------------------------
    def trainable_parameters(self) -> dict[str, int]:
        counts = {"lora": 0, "heads": 0, "frozen": 0}
        for name, p in self.named_parameters():
            if not p.requires_grad:
                counts["frozen"] += p.numel()
            elif "lora_" in name:
                counts["lora"] += p.numel()
            else:
                counts["heads"] += p.numel()
        counts["trainable"] = counts["lora"] + counts["heads"]
        return counts

    # -- persistence -----------------------------------------------------------------------------------------
    def save(self, directory: Path) -> None:
        """config.json, stats.json, heads.safetensors, the LoRA adapter, the processor (and a tiny base model)."""
        from peft import get_peft_model_state_dict
        from transformers.utils import logging as hf_logging

        hf_logging.disable_progress_bar()
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        # "type": LeRobot reads this folder too (--policy.path, lerobot_policy_magvla), with its processor files
        (out / "config.json").write_text(json.dumps({"type": LEROBOT_TYPE, **asdict(self.config)}, indent=1))
        write_processors(out)
        (out / "stats.json").write_text(json.dumps(asdict(self.stats), indent=1))
        heads = {k: v.detach().contiguous() for k, v in self.state_dict().items() if not k.startswith("backbone.")}
        save_file(heads, str(out / "heads.safetensors"))
        if self.backbone.lora_enabled and self.config.backbone.lora is not None:  # in PEFT's own format
            from magvla_model.backbones.base import PEFT_PREFIX, peft_lora_config

            lora = get_peft_model_state_dict(self.backbone.vlm)
            tensors = {PEFT_PREFIX + k: v.contiguous() for k, v in lora.items()}
            save_file(tensors, str(out / "adapter_model.safetensors"), metadata={"format": "pt"})
            peft_lora_config(self.config.backbone.lora, getattr(self.backbone, "source", None)).save_pretrained(
                str(out)
            )
        if self.config.backbone.tiny:  # no hub has these weights: keep the base model too
            base = {k: v.contiguous() for k, v in self.backbone.vlm.state_dict().items() if "lora_" not in k}
            save_file(base, str(out / "backbone.safetensors"))
        elif getattr(self.backbone, "source", None):  # the base stays where it is: record which weights it was
            from magvla_model.backbones.base import base_weights

            (out / "base.json").write_text(json.dumps(base_weights(self.backbone.source), indent=1))
        self.backbone.processor.save_pretrained(str(out / "processor"))

    @classmethod
    def from_pretrained(cls, directory: Path) -> MagVLAPolicy:
        from peft import set_peft_model_state_dict

        src = Path(directory)
        config, stats = _read_saved(src)
        _check_weights(src, config)  # before the model is built: damage is named in a moment, not after minutes
        policy = cls(config, stats)
        if config.backbone.tiny:
            policy.backbone.vlm.load_state_dict(_tensors(src / "backbone.safetensors"), strict=False)
        if config.backbone.lora is not None:
            from magvla_model.backbones.base import PEFT_PREFIX

            # PEFT's names (full model) or, in runs saved before 0.2, names relative to the inner model
            adapter = {k.removeprefix(PEFT_PREFIX): v for k, v in _tensors(src / "adapter_model.safetensors").items()}
            set_peft_model_state_dict(policy.backbone.vlm, adapter)
        missing = policy.load_state_dict(_tensors(src / "heads.safetensors"), strict=False)
        unexpected = [k for k in missing.unexpected_keys if not k.startswith("backbone.")]
        if unexpected:
            raise BadInput(f"{src}: heads.safetensors has unknown weights {unexpected[:3]}")
        return policy

    @staticmethod
    def check_saved(directory: Path, base: bool = True) -> PolicyConfig:
        """The saved policy's config, after checking the folder without building the model: config.json and
        stats.json read, every weights file it needs there and whole (safetensors headers cover each file), a hub
        backbone's base weights the ones it was trained on and (``base``) on this machine. A ValueError names what
        is missing or damaged. Cheap where ``from_pretrained`` is not (a 7B backbone): for checking before long work."""
        from magvla_model.backbones import weights_source
        from magvla_model.backbones.base import require_weights

        src = Path(directory)
        config, _ = _read_saved(src)
        _check_weights(src, config)
        weights = weights_source(config.backbone) if base else None
        if weights is not None:
            require_weights(*weights)
        return config


def _read_saved(src: Path) -> tuple[PolicyConfig, NormStats]:
    """config.json (a bundled backbone resolved to its folder) and stats.json of the saved policy at ``src``,
    with the base weights checked against the ones it was trained on; one line for what is missing or damaged."""
    if not (src / "config.json").is_file():
        raise BadInput(f"{src}: not a saved Mag-VLA policy (no config.json)")
    try:
        config = _policy_config(json.loads((src / "config.json").read_text()))
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as exc:
        raise BadInput(f"{src / 'config.json'}: not a valid policy config ({exc})") from None
    model_id = config.backbone.model_id
    if model_id and not Path(model_id).is_absolute() and (src / model_id).is_dir():  # an exported backbone
        config = replace(config, backbone=replace(config.backbone, model_id=str(src / model_id)))
    try:
        stats = NormStats(**json.loads((src / "stats.json").read_text()))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError, TypeError) as exc:
        raise BadInput(f"{src / 'stats.json'}: missing or damaged ({exc})") from None
    if (src / "base.json").is_file():
        try:
            saved = json.loads((src / "base.json").read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            saved = None
        if not isinstance(saved, dict):
            raise BadInput(f"{src / 'base.json'}: damaged (it names the base weights the policy was trained on)")
        _check_base(src, saved, config.backbone.model_id or saved.get("model_id"))
    return config, stats


def _weights_files(src: Path, config: PolicyConfig) -> list[Path]:
    """The weights files a policy saved with ``config`` has (``save``): the heads, the LoRA adapter where it was
    trained with LoRA, the base model where it is a tiny one. A missing one is damage, never a silent default."""
    files = [src / "heads.safetensors"]
    if config.backbone.lora is not None:
        files.append(src / "adapter_model.safetensors")
    if config.backbone.tiny:
        files.append(src / "backbone.safetensors")
    return files


def _check_weights(src: Path, config: PolicyConfig) -> None:
    """Every weights file the policy saved with ``config`` needs is there and whole (its safetensors header
    parses and covers the file); one line naming the first that is missing or damaged."""
    from safetensors import safe_open

    def header(path: str) -> None:
        with safe_open(path, "pt"):
            pass

    for path in _weights_files(src, config):
        _safetensors(path, header)


def _check_base(src: Path, saved: dict[str, Any], model_id: str | None) -> None:
    """Refuse to load a policy over base weights other than the ones it was trained on (one line)."""
    from magvla_model.backbones.base import base_weights

    if saved.get("fingerprint") is None or model_id is None:
        return
    now = base_weights(model_id)
    if now["fingerprint"] is not None and now["fingerprint"] != saved["fingerprint"]:
        raise BadInput(
            f"{src}: trained on base weights {saved['fingerprint'][:12]} from {saved['model_id']}, but {model_id} now "
            f"holds {now['fingerprint'][:12]}; point it at the weights the policy was trained on"
        )


def _tensors(path: Path) -> dict[str, torch.Tensor]:
    """A safetensors file's tensors, or one line naming it when it is missing, cut short or not safetensors."""
    return _safetensors(path, load_file)


def _safetensors[T](path: Path, read: Callable[[str], T]) -> T:
    """``read(path)`` of a policy's safetensors file, or one line naming it when it is missing, cut short or not
    safetensors (the check before a load and the load itself say the same)."""
    if not path.is_file():
        raise BadInput(f"{path}: missing (the policy folder is incomplete)")
    try:
        return read(str(path))
    except Exception as exc:  # noqa: BLE001 - safetensors raises its own error types for damaged files
        raise BadInput(f"{path}: damaged or cut short ({str(exc).splitlines()[0]})") from None


def _policy_config(d: dict[str, Any]) -> PolicyConfig:
    bb = dict(d["backbone"])
    lora = bb.pop("lora")
    backbone = BackboneConfig(**bb, lora=LoRAConfig(**(lora | {"targets": tuple(lora["targets"])})) if lora else None)
    return PolicyConfig(
        backbone=backbone,
        phase=PhaseHeadConfig(**d["phase"]),
        head=HeadConfig(**d["head"]),
        state_dim=d["state_dim"],
        smooth_l1_beta=d["smooth_l1_beta"],
        motion_token=d.get("motion_token", False),  # runs saved before the options have none
        motion_token_dropout=d.get("motion_token_dropout", 0.0),
    )
