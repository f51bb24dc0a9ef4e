"""``--policy.type=magvla``: a saved Mag-VLA policy's config.json as LeRobot reads it, and how it runs."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import PreTrainedConfig

from magvla_data.contract import action_error
from magvla_data.errors import ConfigError
from magvla_model.rollout_config import Execution

# the fields of magvla_model.config.PolicyConfig as config.json holds them (tests check the two agree)
POLICY_FIELDS = ("backbone", "phase", "head", "state_dim", "smooth_l1_beta", "motion_token", "motion_token_dropout")


@PreTrainedConfig.register_subclass("magvla")
@dataclass
class MagvlaConfig(PreTrainedConfig):
    """A saved Mag-VLA policy run by LeRobot's tools.

    Args:
        backbone: The saved PolicyConfig's backbone (read by magvla; not an option).
        phase: The saved PolicyConfig's phase head.
        head: The saved PolicyConfig's action head.
        state_dim: The saved PolicyConfig's state size.
        smooth_l1_beta: The saved PolicyConfig's loss parameter.
        motion_token: The saved PolicyConfig's motion token switch.
        motion_token_dropout: The saved PolicyConfig's motion token dropout.
        execution: How chunks become actions: ensemble (the paper's temporal ensembling), newest or chunk (as
            magvla rollout's --execution).
        decay: Temporal-ensembling lambda (as magvla rollout's --ensemble-decay).
        jpeg_quality: JPEG quality each frame goes through before the policy sees it (0: frames as given; the
            magvla env's frames are already as recorded; a live magvla_sim robot's are not: 85 there).
        seed: Seed of a generative head's sampling.
        action: What an action is: ``delta`` (ticks per step, as magvla datasets' action and ``--env.type=magvla``)
            or ``position`` (the observed state plus the delta: target ticks, for a robot with
            ``--robot.action=position``; a chunk's targets add its deltas up).
    """

    backbone: dict[str, Any] = field(default_factory=dict)
    phase: dict[str, Any] = field(default_factory=dict)
    head: dict[str, Any] = field(default_factory=dict)
    state_dim: int = 4
    smooth_l1_beta: float = 1.0
    motion_token: bool = False
    motion_token_dropout: float = 0.0
    execution: str = "ensemble"
    decay: float = 0.01
    jpeg_quality: int = 0
    seed: int = 0
    action: str = "delta"
    push_to_hub: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.execution not in set(Execution):
            raise ConfigError(f"--policy.execution must be one of {', '.join(Execution)}, got {self.execution!r}")
        if not self.decay >= 0:
            raise ConfigError(f"--policy.decay must be >= 0, got {self.decay!r}")
        if (why := action_error(self.action)) is not None:
            raise ConfigError(f"--policy.action {why}")
        if not 0 <= self.jpeg_quality <= 100:
            raise ConfigError(f"--policy.jpeg_quality must be in 0..100 (0: frames as given), got {self.jpeg_quality}")

    @property
    def observation_delta_indices(self) -> None:
        return None  # the history is the controller's: one frame and state per step come in

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(int(self.head.get("chunk", 1))))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> Any:
        raise NotImplementedError("Mag-VLA trains with magvla train (docs/training.md), not lerobot-train")

    def get_scheduler_preset(self) -> Any:
        raise NotImplementedError("Mag-VLA trains with magvla train (docs/training.md), not lerobot-train")

    def validate_features(self) -> None:
        """Mag-VLA sees the microscope image and the arms' state; it predicts the 4 arm deltas."""
        if self.output_features and "action" in self.output_features:
            shape = tuple(self.output_features["action"].shape)
            if shape != (4,):
                raise ConfigError(f"Mag-VLA predicts 4 arm deltas (ticks), the env wants an action of shape {shape}")
