"""One config dataclass per component of the Mag-VLA policy; every field documented and validated."""

from __future__ import annotations

from dataclasses import dataclass, field

from magvla_data.errors import ConfigError

BACKBONES = (
    "qwen2.5-vl-tiny",
    "qwen2.5-vl-3b",
    "qwen2.5-vl-7b",
    "gemma3-tiny",
    "gemma3-4b",
    "minicpm-v-tiny",
    "minicpm-v-4.6",
)
HEADS = ("act", "mlp", "diffusion", "flow")


@dataclass(frozen=True)
class LoRAConfig:
    """LoRA on the language model only (the vision tower stays frozen).

    Args:
        r: Rank.
        alpha: Scale (alpha / r multiplies the update).
        dropout: Dropout on the LoRA path.
        targets: Projections of the language model that get adapters.
    """

    r: int = 16
    alpha: int = 32
    dropout: float = 0.1
    targets: tuple[str, ...] = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")

    def __post_init__(self) -> None:
        if self.r < 1 or self.alpha < 1:
            raise ConfigError("LoRAConfig.r and alpha must be >= 1")
        if not 0 <= self.dropout < 1:
            raise ConfigError(f"LoRAConfig.dropout must be in [0, 1), got {self.dropout!r}")
        if not self.targets:
            raise ConfigError("LoRAConfig.targets must name at least one projection")


@dataclass(frozen=True)
class BackboneConfig:
    """The vision-language backbone.

    Args:
        name: One of ``BACKBONES``; ``*-tiny`` builds a small random model of that architecture from a config,
            offline.
        model_id: Hub id or local path of the pretrained weights (ignored by tiny variants).
        image_size: Frames are resized to image_size x image_size (448 in the paper).
        history: Frames per observation (4 in the paper).
        bf16: Run the backbone in bfloat16.
        lora: LoRA settings, or None to freeze the language model too.
    """

    name: str = "qwen2.5-vl-tiny"
    model_id: str | None = None
    image_size: int = 56
    history: int = 4
    bf16: bool = False
    lora: LoRAConfig | None = field(default_factory=LoRAConfig)

    def __post_init__(self) -> None:
        if self.name not in BACKBONES:
            raise ConfigError(f"BackboneConfig.name must be one of {', '.join(BACKBONES)}, got {self.name!r}")
        if self.image_size < 28 or self.image_size % 28:
            raise ConfigError(
                f"BackboneConfig.image_size must be a multiple of 28 (patch 14 x merge 2), got {self.image_size}"
            )
        if self.history < 1:
            raise ConfigError("BackboneConfig.history must be >= 1")

    @property
    def tiny(self) -> bool:
        """A ``*-tiny`` variant: random, built from a config, offline; no hub has its weights, so a saved policy
        keeps its base model (``backbone.safetensors``) and ``model_id`` is ignored."""
        return self.name.endswith("-tiny")


@dataclass(frozen=True)
class PhaseHeadConfig:
    """Motion-aware phase head.

    Args:
        motion_window: States in the short history window the motion feature is computed from.
        hidden: Width of the MLP.
        teacher_forcing: Probability of conditioning the decoder on the ground-truth phase during training
            (the rest of the time the predicted phase is used, as at inference).
        loss_weight: lambda_phase of the training objective.
    """

    motion_window: int = 4
    hidden: int = 256
    teacher_forcing: float = 0.5
    loss_weight: float = 0.5

    def __post_init__(self) -> None:
        if self.motion_window < 2:
            raise ConfigError("PhaseHeadConfig.motion_window must be >= 2 (a motion feature needs two states)")
        if self.hidden < 1:
            raise ConfigError("PhaseHeadConfig.hidden must be >= 1")
        if not 0 <= self.teacher_forcing <= 1:
            raise ConfigError("PhaseHeadConfig.teacher_forcing must be in [0, 1]")
        if self.loss_weight < 0:
            raise ConfigError("PhaseHeadConfig.loss_weight must be >= 0")


@dataclass(frozen=True)
class HeadConfig:
    """The action head on the phase-conditioned memory.

    Args:
        kind: act (the paper's), mlp, diffusion or flow.
        chunk: Actions per chunk (5 in the paper).
        action_dim: Action dimension (4: dx, dy of both arms).
        d_model: Width of the head's transformer / MLP.
        layers: Decoder layers (ACT: 2 in the paper) or denoiser layers.
        heads: Attention heads.
        dropout: Dropout inside the head.
        diffusion_steps: DDPM training steps (diffusion).
        inference_steps: Sampling steps at inference (DDIM for diffusion, Euler for flow).
        clip_sample: Diffusion: each DDIM step clips its x0 estimate to +-clip_sample (normalised units: the
            action's z-score), as diffusers' ``clip_sample`` (LeRobot's Diffusion Policy clips too).
    """

    kind: str = "act"
    chunk: int = 5
    action_dim: int = 4
    d_model: int = 256
    layers: int = 2
    heads: int = 8
    dropout: float = 0.1
    diffusion_steps: int = 100
    inference_steps: int = 10
    clip_sample: float = 5.0

    def __post_init__(self) -> None:
        if self.kind not in HEADS:
            raise ConfigError(f"HeadConfig.kind must be one of {', '.join(HEADS)}, got {self.kind!r}")
        if self.chunk < 1 or self.action_dim < 1 or self.layers < 1:
            raise ConfigError("HeadConfig.chunk, action_dim and layers must be >= 1")
        if self.d_model % self.heads:
            raise ConfigError("HeadConfig.d_model must be divisible by heads")
        if not 0 <= self.dropout < 1:
            raise ConfigError("HeadConfig.dropout must be in [0, 1)")
        if self.inference_steps < 1 or self.diffusion_steps < self.inference_steps:
            raise ConfigError("HeadConfig.inference_steps must be in 1..diffusion_steps")
        if not self.clip_sample > 0:
            raise ConfigError("HeadConfig.clip_sample must be > 0")


@dataclass(frozen=True)
class PolicyConfig:
    """The whole Mag-VLA policy.

    Args:
        backbone: Vision-language backbone.
        phase: Phase head.
        head: Action head.
        state_dim: State dimension (4: x, y of both arms).
        smooth_l1_beta: Transition point of the SmoothL1 chunk loss (1 in the paper).
        motion_token: Also give the action decoder the last ``phase.motion_window - 1`` state steps (the arms'
            recent displacements, normalised like actions) as one more memory token. Off in the paper, whose
            decoder sees the current state only and leaves the state history to the phase head; an ablation here
            (docs/results.md, "A motion token for the decoder").
        motion_token_dropout: Probability, per training sample, that the motion token is masked out of the
            memory (the decoder and the phase head attend to the rest only); never at inference. Past-motion
            dropout against the "copycat" failure of policies that read their own action history (Bansal et al.,
            ChauffeurNet, 2018; Wen et al., NeurIPS 2020): the decoder has to predict from the images and the
            state alone on a share of the samples. 0 (the default) keeps the token always; needs ``motion_token``.
    """

    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    phase: PhaseHeadConfig = field(default_factory=PhaseHeadConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    state_dim: int = 4
    smooth_l1_beta: float = 1.0
    motion_token: bool = False
    motion_token_dropout: float = 0.0

    def __post_init__(self) -> None:
        if self.state_dim < 1:
            raise ConfigError("PolicyConfig.state_dim must be >= 1")
        if not 0 <= self.motion_token_dropout < 1:
            raise ConfigError(f"PolicyConfig.motion_token_dropout must be in [0, 1), got {self.motion_token_dropout!r}")
        if self.motion_token_dropout > 0 and not self.motion_token:
            raise ConfigError("PolicyConfig.motion_token_dropout needs PolicyConfig.motion_token")
        if not self.smooth_l1_beta > 0:
            raise ConfigError("PolicyConfig.smooth_l1_beta must be > 0")
