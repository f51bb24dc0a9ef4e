"""The simulated rig stepped by a caller at the control rate: what a gym env (LeRobot's ``lerobot-eval``, through
``lerobot_env_magvla``) drives, with ``magvla rollout --backend sim``'s layouts, limits and success rule.

    reset(layout_seed) ──► SimRig(task, seed) ──► observation: the microscope frame as recorded (JPEG, (H, W, 3)
                                                   uint8 RGB) and both arms' positions (4,) ticks
    step(action) ──► targets = the rig's workspace and speed limits (state + action) ──► both arms, at the speed
                     that reaches them in one control period ──► physics for 1 / control_hz s (240 Hz) ──► obs

Actions are deltas (4,) ticks, like magvla datasets' ``action`` (next state - state). The episode ends when the
cargo has been in the goal for ``hold_s`` (success: transport; approach is the robot engaging the cargo) or at
``max_duration_s``: the rules, step timing and layouts of ``magvla_model.rollout.run_trial`` with no simulated
latency, so the same actions give the same trajectory (``tests/sim/test_env.py`` checks it step by step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from magvla_data.contract import check_task
from magvla_data.errors import ConfigError
from magvla_data.jpeg import RECORD_QUALITY, as_recorded
from magvla_data.prompts import assign_prompt
from magvla_data.rig.limits import SafetyLimits, arm_state_ticks, command_limited
from magvla_data.sim.rig import SimRig, SimRigConfig


@dataclass(frozen=True)
class SimEnvConfig:
    """Closed-loop episodes of the simulated rig, one action per control step.

    Args:
        task: A, B or C.
        control_hz: Control rate, Hz (the dataset's 10 Hz).
        max_duration_s: Longest episode, s.
        hold_s: An episode ends this long after the cargo reaches the goal, s.
        jpeg_quality: JPEG quality each frame goes through before it is observed, as the recorders store frames
            (None: the rendered frames).
        prompt_seed: Seed of the prompt drawn per layout (from the task's 70-prompt pool, as magvla rollout).
    """

    task: str = "A"
    control_hz: float = 10.0
    max_duration_s: float = 60.0
    hold_s: float = 0.5
    jpeg_quality: int | None = RECORD_QUALITY
    prompt_seed: int = 0

    def __post_init__(self) -> None:
        check_task(self.task, "task")
        if not (math.isfinite(self.control_hz) and self.control_hz > 0):
            raise ConfigError(f"control_hz must be a finite number > 0, got {self.control_hz!r}")
        if not (math.isfinite(self.max_duration_s) and self.max_duration_s > 0):
            raise ConfigError(f"max_duration_s must be a finite number > 0, got {self.max_duration_s!r}")
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0):
            raise ConfigError(f"hold_s must be a finite number >= 0, got {self.hold_s!r}")
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"jpeg_quality must be in 1..100 (None: rendered frames), got {self.jpeg_quality!r}")

    @property
    def max_steps(self) -> int:
        """Control steps in the longest episode."""
        return math.ceil(self.max_duration_s * self.control_hz - 1e-9)


@dataclass(frozen=True)
class Observation:
    frame_rgb: np.ndarray  # (H, W, 3) uint8, as recorded
    state_ticks: np.ndarray  # (4,) float32: x_left, y_left, x_right, y_right


class SimEnv:
    """One simulated episode at a time (``reset``), stepped one control period per ``step``."""

    def __init__(self, config: SimEnvConfig) -> None:
        self.config = config
        self.dt_s = 1.0 / config.control_hz
        self.rig: SimRig | None = None
        self.layout_seed: int | None = None
        self.prompt = ""
        self.steps = 0
        self.clipped_steps = 0
        self.ended_by: str | None = None  # "goal" (held in the goal) or "time"

    def reset(self, layout_seed: int) -> Observation:
        """A fresh rig on layout ``layout_seed`` (10000 and up: layouts no recording uses)."""
        cfg = self.config
        self.rig = SimRig(SimRigConfig(task=cfg.task, seed=layout_seed))
        self.limits = SafetyLimits.of_mappings(self.rig.config.mapping)
        self.layout_seed = layout_seed
        self.prompt = assign_prompt(cfg.task, f"rollout-{layout_seed}", cfg.prompt_seed, split="test").text
        self.steps = self.clipped_steps = 0
        self.ended_by = None
        return self.observe()

    def observe(self) -> Observation:
        rig = self._rig()
        frame = rig.render()
        if self.config.jpeg_quality is not None:
            frame = as_recorded(frame, self.config.jpeg_quality)
        return Observation(frame, arm_state_ticks(rig.manipulators).astype(np.float32))

    def step(self, action_ticks: np.ndarray) -> Observation:
        """Both arms towards state + ``action_ticks`` (4,) within the limits, then one control period of physics
        (less when the episode ends inside it: ``ended_by``)."""
        rig = self._rig()
        if self.ended_by is not None:
            raise RuntimeError("the episode has ended: reset() first")
        action = np.asarray(action_ticks, dtype=float).reshape(4)
        if not np.isfinite(action).all():
            raise ValueError(f"action must be 4 finite numbers (ticks), got {action.tolist()}")
        state = arm_state_ticks(rig.manipulators)
        _, clipped = command_limited(
            rig.manipulators, state, action, self.limits, self.dt_s, rig.config.manipulator.um_per_tick
        )
        self.clipped_steps += clipped
        self.steps += 1
        physics_hz = rig.world.config.physics_hz
        until = round(self.steps * self.dt_s * physics_hz)
        while rig.steps < until and self.ended_by is None:
            rig.step()
            if rig.ground_truth.held_in_goal(rig.t_s, self.config.hold_s):
                self.ended_by = "goal"
            elif rig.t_s >= self.config.max_duration_s:
                self.ended_by = "time"
        return self.observe()

    @property
    def approach_success(self) -> bool:
        return self._rig().ground_truth.approach_success

    @property
    def transport_success(self) -> bool:
        return self._rig().ground_truth.transport_success

    def _rig(self) -> SimRig:
        if self.rig is None:
            raise RuntimeError("no episode yet: reset() first")
        return self.rig
