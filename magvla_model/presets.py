"""Named training presets: the paper's set-up per backbone, and CPU presets that train in minutes on 2 cores.

``magvla train DS --out RUN --preset magvla-7b`` is the paper: Qwen2.5-VL-7B with LoRA r16/alpha32/dropout 0.1,
448x448 frames, 4-frame history, chunk 5, AdamW (weight decay 0.01), cosine schedule over 5000 steps, effective
batch 64, bf16, brightness x[0.85, 1.15] (p 0.5) and contrast x[0.90, 1.10] (p 0.3). The paper gives no learning
rate or warm-up; the presets use 1e-4 with 100 warm-up steps (LoRA fine-tuning's usual range).
"""

from __future__ import annotations

import difflib
import re
from dataclasses import asdict, dataclass, field, fields, replace

from magvla_data.errors import BadInput, ConfigError
from magvla_model.config import BackboneConfig, HeadConfig, PolicyConfig
from magvla_model.data import AugmentConfig


@dataclass(frozen=True)
class TrainConfig:
    """The optimisation.

    Args:
        steps: Optimiser steps.
        batch_size: Effective batch (summed over processes and accumulation).
        micro_batch: Most samples per process per forward pass (lowered to batch_size / processes when that is
            smaller); batch_size / (micro_batch x processes) micro-batches are accumulated per step.
        lr: Peak learning rate (AdamW).
        weight_decay: AdamW weight decay.
        warmup_steps: Linear warm-up before the cosine decay to 0.
        grad_clip: Largest gradient norm (0 = no clipping).
        eval_every: Steps between validations on the val split (and at the end).
        val_samples: Val samples used per validation (evenly spaced over the split; 0 = all).
        save_every: Steps between checkpoints (and at the end).
        log_every: Steps between train-loss lines in metrics.jsonl.
        seed: Seed of the sample order, augmentation, dropout and the heads' initialisation.
        augment: Photometric augmentation, or None.
        keyframe_weight: How much the step draw favours the samples where the arms change their motion (the
            keyframes of Wen et al., ICML 2021, against the copycat failure of policies that see their past
            motion): a sample is drawn with probability proportional to ``1 - w + w * e / mean(e)``, e its
            copycat error (``SplitData.copycat_error``). 0 (the default) draws uniformly; 1 in proportion to e.
    """

    steps: int = 5000
    batch_size: int = 64
    micro_batch: int = 4
    lr: float = 1e-4
    weight_decay: float = 0.01
    warmup_steps: int = 100
    grad_clip: float = 1.0
    eval_every: int = 500
    val_samples: int = 512
    save_every: int = 1000
    log_every: int = 10
    seed: int = 0
    augment: AugmentConfig | None = field(default_factory=AugmentConfig)
    keyframe_weight: float = 0.0

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "micro_batch", "eval_every", "save_every", "log_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.batch_size % self.micro_batch:
            raise ConfigError(f"TrainConfig.batch_size {self.batch_size} must be a multiple of TrainConfig.micro_batch")
        if not self.lr > 0 or self.weight_decay < 0 or self.grad_clip < 0:
            raise ConfigError("TrainConfig.lr must be > 0, weight_decay and grad_clip >= 0")
        if self.warmup_steps < 0:
            raise ConfigError("TrainConfig.warmup_steps must be >= 0")
        if self.val_samples < 0:
            raise ConfigError("TrainConfig.val_samples must be >= 0")
        if not 0 <= self.keyframe_weight <= 1:
            raise ConfigError(f"TrainConfig.keyframe_weight must be in [0, 1], got {self.keyframe_weight!r}")


@dataclass(frozen=True)
class Preset:
    """A named policy + training configuration."""

    name: str
    description: str
    policy: PolicyConfig
    train: TrainConfig


def _paper(backbone: str, image_size: int = 448) -> PolicyConfig:
    return PolicyConfig(backbone=BackboneConfig(name=backbone, image_size=image_size, history=4, bf16=True))


_PAPER_TRAIN = TrainConfig()
_CPU_TRAIN = TrainConfig(
    steps=400,
    batch_size=32,
    micro_batch=32,
    lr=1e-3,
    warmup_steps=20,
    eval_every=100,
    val_samples=256,
    save_every=200,
    log_every=5,
)
_CPU_POLICY = PolicyConfig(
    backbone=BackboneConfig(name="qwen2.5-vl-tiny", image_size=112, history=4),
    head=HeadConfig(d_model=128, heads=4),
)

PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            "magvla-7b",
            "the paper: Qwen2.5-VL-7B + LoRA, 448 px, ACT head, 5000 steps, batch 64, bf16",
            _paper("qwen2.5-vl-7b"),
            _PAPER_TRAIN,
        ),
        Preset(
            "magvla-3b",
            "as magvla-7b with Qwen2.5-VL-3B (the paper's backbone ablation)",
            _paper("qwen2.5-vl-3b"),
            _PAPER_TRAIN,
        ),
        Preset("gemma3-4b", "as magvla-7b with Gemma-3-4B (backbone ablation)", _paper("gemma3-4b"), _PAPER_TRAIN),
        Preset(
            "minicpm-v", "as magvla-7b with MiniCPM-V 4.6 (backbone ablation)", _paper("minicpm-v-4.6"), _PAPER_TRAIN
        ),
        Preset(
            "cpu",
            "tiny random Qwen2.5-VL (offline), 112 px, 400 steps, batch 32: minutes on 2 CPU cores",
            _CPU_POLICY,
            _CPU_TRAIN,
        ),
        Preset(
            "cpu-tiny",
            "as cpu with 56 px frames and 60 steps: a smoke test of the whole pipeline",
            replace(_CPU_POLICY, backbone=replace(_CPU_POLICY.backbone, image_size=56)),
            replace(
                _CPU_TRAIN,
                steps=60,
                batch_size=16,
                micro_batch=16,
                warmup_steps=5,
                eval_every=30,
                save_every=30,
                val_samples=64,
            ),
        ),
    )
}


class PresetError(BadInput):
    """An unknown preset name."""


def get_preset(name: str) -> Preset:
    """The preset called ``name``; an unknown name raises with the closest matches."""
    if name in PRESETS:
        return PRESETS[name]
    close = difflib.get_close_matches(name, PRESETS, n=2, cutoff=0.4)
    hint = f"did you mean {' or '.join(close)}? " if close else ""
    raise PresetError(f"unknown preset {name!r}: {hint}presets are {', '.join(PRESETS)}")


@dataclass(frozen=True)
class TrainOptions:
    """A preset with single fields overridden: what ``magvla train``'s options choose. Each value is checked by
    the config it lands in (``PolicyConfig``, ``HeadConfig``, ``BackboneConfig``, ``TrainConfig``); a refusal
    names the option.

    Args:
        preset: Preset: the backbone, head and optimisation (magvla train --help lists them).
        head: Action head: act, mlp, diffusion or flow (None: the preset's).
        steps: Optimiser steps (None: the preset's).
        batch_size: Effective batch, over processes and accumulation (None: the preset's; the micro-batch is
            lowered to it when larger).
        micro_batch: Samples per process per forward pass (None: the preset's).
        lr: Peak learning rate (None: the preset's).
        image_size: Frame side in pixels, a multiple of 28 (None: the preset's).
        model_id: Hub id or local path of the backbone's weights (None: the preset's).
        eval_every: Steps between validations (None: the preset's).
        save_every: Steps between checkpoints (None: the preset's).
        seed: Seed of sampling, augmentation, dropout and initialisation (None: the preset's).
        no_augment: Turn the photometric augmentation off.
        motion_token: Give the action decoder the arms' last state steps as one more token (not in the paper;
            docs/results.md).
        motion_token_dropout: With motion_token: the share of training samples whose motion token is masked out
            (0 keeps it always; e.g. 0.5 against the copycat failure, docs/results.md; None: the preset's).
        keyframe_weight: How much the sample draw favours keyframes, where copying the arms' last step is wrong
            (0 uniform, 1 in proportion to that error; against the copycat failure, docs/training.md; None: the
            preset's).
    """

    preset: str = "cpu"
    head: str | None = None
    steps: int | None = None
    batch_size: int | None = None
    micro_batch: int | None = None
    lr: float | None = None
    image_size: int | None = None
    model_id: str | None = None
    eval_every: int | None = None
    save_every: int | None = None
    seed: int | None = None
    no_augment: bool = False
    motion_token: bool = False
    motion_token_dropout: float | None = None
    keyframe_weight: float | None = None

    def __post_init__(self) -> None:
        self.resolve()  # every override checked where it lands

    def resolve(self) -> tuple[PolicyConfig, TrainConfig]:
        """The preset's policy and training configurations with the overrides applied."""
        chosen = get_preset(self.preset)
        given = {name: value for name, value in asdict(self).items() if value is not None and value is not False}
        policy, train = chosen.policy, chosen.train
        try:
            if self.head is not None:
                policy = replace(policy, head=replace(policy.head, kind=self.head))
            backbone = {k: given[k] for k in ("image_size", "model_id") if k in given}
            if backbone:
                policy = replace(policy, backbone=replace(policy.backbone, **backbone))
            motion = {k: given[k] for k in ("motion_token", "motion_token_dropout") if k in given}
            if motion:
                policy = replace(policy, **motion)
            changes = {k: given[k] for k in _TRAIN_OPTIONS if k in given}
            if self.batch_size is not None and self.micro_batch is None:
                changes["micro_batch"] = min(train.micro_batch, self.batch_size)
            if self.no_augment:
                changes["augment"] = None
            train = replace(train, **changes)
        except ConfigError as exc:  # the config's field named as the option that set it
            raise ConfigError(_CONFIG_FIELD.sub(_option_of, str(exc))) from None
        return policy, train


_TRAIN_OPTIONS = ("steps", "batch_size", "micro_batch", "lr", "eval_every", "save_every", "seed", "keyframe_weight")
_CONFIG_FIELD = re.compile(r"\b(?:TrainConfig|PolicyConfig|HeadConfig|BackboneConfig)\.(\w+)")


def _option_of(match: re.Match[str]) -> str:
    """The option of a config field that ``TrainOptions`` sets (``HeadConfig.kind`` is ``--head``), else the field."""
    name = "head" if match.group(0) == "HeadConfig.kind" else match.group(1)
    options = {f.name for f in fields(TrainOptions)}
    return f"--{name.replace('_', '-')}" if name in options else match.group(0)
