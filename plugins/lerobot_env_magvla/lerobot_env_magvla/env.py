"""``MagvlaEnvConfig`` (``--env.type=magvla``) and ``MagvlaEnv``, the gymnasium env over ``magvla_data.sim.env``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from magvla_data.contract import DATASET_FPS, IMAGE_KEY, RECORD_QUALITY, RobotAction, action_error
from magvla_data.errors import ConfigError
from magvla_data.frames import frame_size_error, resize_frame
from magvla_data.rig.interfaces import FRAME_HEIGHT_PX, FRAME_WIDTH_PX
from magvla_data.sim.env import SimEnv, SimEnvConfig

CAMERA = "microscope"  # observation["pixels"][CAMERA] -> observation.images.microscope


@EnvConfig.register_subclass("magvla")
@dataclass
class MagvlaEnvConfig(EnvConfig):
    """``--env.type=magvla``: the simulated rig's closed-loop trials.

    Args:
        task: A, B or C (increasing bend of the transport path).
        fps: Control rate, Hz (magvla datasets' 10 Hz).
        episode_length: Longest episode, control steps (600: magvla rollout's 60 s).
        hold_s: An episode ends this long after the cargo reaches the goal, s.
        seed_offset: Layout of an episode = seed_offset + the seed lerobot-eval resets it with (its --seed, 1000
            by default, + the episode's index): 9000 puts lerobot-eval's default on magvla rollout's unseen
            evaluation layouts, 10000 and up.
        jpeg_quality: JPEG quality of the observed frames, as the recorders store them (0: rendered frames).
        prompt_seed: Seed of the prompt drawn per layout (as magvla rollout's --prompt-seed).
        action: What an action is: ``delta`` (ticks per step, magvla datasets' action) or ``position`` (target
            ticks, as a dataset recorded with ``--robot.action=position`` has them: LeRobot's dagger), either way
            through the rig's limits.
        image_width: Width of the observed frames, px: the recorded 1280, or smaller as a dataset built with
            ``build-dataset --image-width`` stores them (the same resize, after the JPEG).
        image_height: Height of the observed frames, px (the recorded 960, or as the dataset's --image-height).
    """

    task: str | None = "A"
    fps: int = DATASET_FPS
    episode_length: int = 600
    hold_s: float = 0.5
    seed_offset: int = 9000
    jpeg_quality: int = RECORD_QUALITY
    prompt_seed: int = 0
    action: str = "delta"
    image_width: int = FRAME_WIDTH_PX
    image_height: int = FRAME_HEIGHT_PX
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(4,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(4,)),
            CAMERA: PolicyFeature(type=FeatureType.VISUAL, shape=(FRAME_HEIGHT_PX, FRAME_WIDTH_PX, 3)),
        }
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {ACTION: ACTION, "agent_pos": OBS_STATE, CAMERA: IMAGE_KEY}
    )

    def __post_init__(self) -> None:
        """A bad option is refused, named as the command line spells it, before LeRobot builds anything."""
        if self.episode_length < 1:
            raise ConfigError(f"--env.episode_length must be >= 1 control steps, got {self.episode_length}")
        if self.fps < 1:
            raise ConfigError(f"--env.fps must be >= 1 Hz, got {self.fps}")
        if (why := action_error(self.action)) is not None:
            raise ConfigError(f"--env.action {why}")
        if (why := frame_size_error(self.image_width, self.image_height)) is not None:
            raise ConfigError(f"--env.image_width/--env.image_height: {why}")
        if self.image_width > FRAME_WIDTH_PX or self.image_height > FRAME_HEIGHT_PX:
            raise ConfigError(
                f"--env.image_width/--env.image_height: {self.image_width}x{self.image_height} px is larger than the "
                f"microscope's {FRAME_WIDTH_PX}x{FRAME_HEIGHT_PX}"
            )
        self.features[CAMERA] = PolicyFeature(type=FeatureType.VISUAL, shape=(self.image_height, self.image_width, 3))
        try:
            self.sim_config()
        except ConfigError as exc:
            raise ConfigError(f"--env.{exc}") from None

    def sim_config(self) -> SimEnvConfig:
        return SimEnvConfig(
            task=str(self.task),
            control_hz=float(self.fps),
            max_duration_s=self.episode_length / self.fps,
            hold_s=self.hold_s,
            jpeg_quality=self.jpeg_quality or None,
            prompt_seed=self.prompt_seed,
        )

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        return {
            "config": self.sim_config(),
            "seed_offset": self.seed_offset,
            "action": self.action,
            "image_size_px": (self.image_width, self.image_height),
        }

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """``{"magvla": {0: VectorEnv}}`` of ``n_envs`` envs (no gym registry: the envs are made here)."""
        kwargs = self.gym_kwargs

        def make() -> gym.Env:
            return MagvlaEnv(**kwargs)

        if use_async_envs and n_envs > 1:
            vec: gym.vector.VectorEnv = gym.vector.AsyncVectorEnv([make] * n_envs, context="forkserver")
        else:
            vec = gym.vector.SyncVectorEnv([make] * n_envs)
        return {self.type: {0: vec}}


class MagvlaEnv(gym.Env):
    """One simulated rig; each ``reset`` a new layout, each ``step`` one control period."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": DATASET_FPS}

    def __init__(
        self,
        config: SimEnvConfig,
        seed_offset: int = 9000,
        action: str = "delta",
        image_size_px: tuple[int, int] = (FRAME_WIDTH_PX, FRAME_HEIGHT_PX),
    ) -> None:
        super().__init__()
        self.image_size_px = image_size_px  # (width, height) of the observed frames
        self.sim = SimEnv(config)
        self.seed_offset = seed_offset
        self.action_kind = RobotAction(action)
        self._state: np.ndarray = np.zeros(4)  # (4,) ticks: the last observation's
        self.render_mode = "rgb_array"
        self._max_episode_steps = config.max_steps  # what lerobot-eval reads (gym's TimeLimit spelling)
        fps = config.control_hz  # an int where it is one: LeRobot's video writer (PyAV) takes no float rate
        self.metadata = {**self.metadata, "render_fps": int(fps) if float(fps).is_integer() else fps}
        self.observation_space = gym.spaces.Dict(
            {
                "pixels": gym.spaces.Dict(
                    {CAMERA: gym.spaces.Box(0, 255, (image_size_px[1], image_size_px[0], 3), dtype=np.uint8)}
                ),
                "agent_pos": gym.spaces.Box(-np.inf, np.inf, (4,), dtype=np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-np.inf, np.inf, (4,), dtype=np.float32)
        self._next_layout = seed_offset + 1000
        self._frame: np.ndarray | None = None

    @property
    def task(self) -> str:
        return self.sim.config.task

    @property
    def task_description(self) -> str:
        """The layout's prompt (what a language-conditioned policy reads)."""
        return self.sim.prompt

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        layout = self.seed_offset + seed if seed is not None else self._next_layout
        self._next_layout = layout + 1
        return self._observation(self.sim.reset(layout)), {"layout_seed": layout, "is_success": False}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        move = np.asarray(action, dtype=float)
        if self.action_kind is RobotAction.POSITION:  # a target: the move from where the arms were observed
            move = move - self._state
        obs = self.sim.step(move)
        success = self.sim.transport_success
        info = {
            "is_success": success,
            "approach_success": self.sim.approach_success,
            "layout_seed": self.sim.layout_seed,
            "clipped_steps": self.sim.clipped_steps,
        }
        terminated = self.sim.ended_by == "goal"
        truncated = not terminated and (self.sim.ended_by == "time" or self.sim.steps >= self._max_episode_steps)
        return self._observation(obs), float(success), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        return self._frame

    def _observation(self, obs: Any) -> dict[str, Any]:
        self._frame = resize_frame(obs.frame_rgb, *self.image_size_px)
        self._state = np.asarray(obs.state_ticks, dtype=float)
        return {"pixels": {CAMERA: self._frame}, "agent_pos": obs.state_ticks}
