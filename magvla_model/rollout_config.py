"""What a closed-loop rollout runs: ``RolloutConfig``, the ways chunks become actions (``Execution``), the layout
seeds each use draws from, and ``SelectConfig`` (the validation rollouts of ``magvla select``).

Torch-free, so that ``magvla rollout --help`` and the command's options (``cli/config_options``) read it without
loading the model side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from magvla_data.contract import TASKS, check_task
from magvla_data.errors import BadInput, ConfigError
from magvla_data.jpeg import RECORD_QUALITY
from magvla_data.record.corrections import FIRST_CORRECTION_SEED

FIRST_ROLLOUT_SEED = 10_000  # layouts from here up are ones no recorded episode used: the evaluation's
FIRST_VALIDATION_SEED = 13_000  # the evaluation layouts are FIRST_ROLLOUT_SEED (10000) up to it
VALIDATION_SEEDS = range(FIRST_VALIDATION_SEED, FIRST_CORRECTION_SEED)  # 13000-19999, magvla select's


class Execution(StrEnum):
    """How the chunks the policy predicts become the executed actions."""

    ensemble = "ensemble"  # the paper's temporal ensembling over every chunk that covers the step
    newest = "newest"  # the newest chunk's action for the step (no ensembling)
    chunk = "chunk"  # plain chunk execution: one chunk's actions in turn, the next inferred as it runs out


@dataclass(frozen=True)
class RolloutConfig:
    """Closed-loop trials of a policy (the simulated rig runs them all; the lab rig one episode).

    Args:
        task: A, B or C.
        trials: Number of trials (sim: unseen layouts, seeds first_seed, first_seed + 1, ...).
        first_seed: Layout seed of the first trial (recordings use small seeds; 10000+ are unseen layouts).
        control_hz: Policy rate, Hz (the dataset's 10 Hz).
        max_duration_s: Longest trial, s.
        hold_s: A trial ends this long after the cargo reaches the goal, s.
        decay: Temporal-ensembling lambda of w_i = exp(-lambda i), i the action's index in its chunk: 0.01 (the
            paper's) averages the overlapping chunks almost evenly; larger values lean on the newest chunk.
        execution: How chunks become actions: ensemble (the paper's temporal ensembling), newest (the newest
            chunk's action for the step), chunk (each chunk's actions in turn, the next inferred as it runs out).
        prompt_seed: Seed of the prompt drawn per trial (from the task's 70-prompt pool).
        latency_ms: Simulated inference latency, ms (sim): the action from the observation at t takes effect at
            t + latency, and the next inference starts when the previous one has ended.
        jpeg_quality: JPEG quality the training sessions were recorded with: every frame goes through it before
            the policy sees it, as recorded frames did (None: uncompressed frames).
        state_envelope_ticks: Keep every command within the demonstrations' state range (the policy's train split)
            widened by this many ticks, as well as the rig's workspace: the policy is not followed where it was
            never trained (None: the workspace only; docs/evaluation.md).
    """

    task: str = "A"
    trials: int = 20
    first_seed: int = FIRST_ROLLOUT_SEED
    control_hz: float = 10.0
    max_duration_s: float = 60.0
    hold_s: float = 0.5
    decay: float = 0.01
    execution: Execution = Execution.ensemble
    prompt_seed: int = 0
    latency_ms: float = 0.0
    jpeg_quality: int | None = RECORD_QUALITY
    state_envelope_ticks: float | None = None

    def __post_init__(self) -> None:
        check_task(self.task, "--task")
        if self.trials < 1:
            raise ConfigError(f"--trials must be >= 1, got {self.trials!r}")
        if self.first_seed < 0:
            raise ConfigError(f"--first-seed must be >= 0, got {self.first_seed!r}")
        for flag, value in (("--max-duration", self.max_duration_s), ("--control-hz", self.control_hz)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{flag} must be a finite number > 0, got {value:g}")
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0):
            raise ConfigError(f"--hold must be a finite number >= 0 s, got {self.hold_s:g}")
        if not (math.isfinite(self.decay) and self.decay >= 0):
            raise ConfigError(f"--ensemble-decay must be >= 0, got {self.decay:g}")
        if not 0 <= self.latency_ms <= 10_000:
            raise ConfigError(f"--latency-ms must be in 0..10000 ms, got {self.latency_ms:g}")
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"--jpeg-quality must be in 0..100 (0: uncompressed frames), got {self.jpeg_quality}")
        if self.state_envelope_ticks is not None and not self.state_envelope_ticks >= 0:
            raise ConfigError(f"--state-envelope must be >= 0 ticks, got {self.state_envelope_ticks:g}")
        if self.execution not in set(Execution):
            raise ConfigError(f"--execution must be one of {', '.join(Execution)}, got {self.execution!r}")
        object.__setattr__(self, "execution", Execution(self.execution))


class SelectError(BadInput):
    """Candidates or a configuration that cannot be selected from; the message names the path or the field."""


@dataclass(frozen=True)
class SelectConfig:
    """The validation rollouts every candidate gets (``RolloutConfig``'s options, the same for all of them).

    Args:
        tasks: The tasks to roll out, a subset of A, B, C.
        trials: Trials per task (layout seeds first_seed, first_seed + 1, ...).
        first_seed: Layout seed of the first trial; every seed must lie in 13000-19999 (``VALIDATION_SEEDS``).
        max_duration_s: Longest trial, s.
        execution: How chunks become actions: ensemble, newest or chunk (as in magvla rollout).
        decay: Temporal-ensembling lambda (as in magvla rollout).
        latency_ms: Simulated inference latency, ms.
        jpeg_quality: The JPEG quality of the training sessions (None: uncompressed frames).
    """

    tasks: tuple[str, ...] = TASKS
    trials: int = 10
    first_seed: int = FIRST_VALIDATION_SEED
    max_duration_s: float = 60.0
    execution: Execution = Execution.ensemble
    decay: float = 0.01
    latency_ms: float = 0.0
    jpeg_quality: int | None = RECORD_QUALITY

    def __post_init__(self) -> None:
        for task in self.tasks:
            check_task(task, "--task")
        if not self.tasks or len(set(self.tasks)) != len(self.tasks):
            raise SelectError(f"--task must be distinct tasks of {', '.join(TASKS)}, got {list(self.tasks)}")
        if self.trials < 1:
            raise SelectError(f"--trials must be >= 1, got {self.trials}")
        last = self.first_seed + self.trials - 1
        if self.first_seed not in VALIDATION_SEEDS or last not in VALIDATION_SEEDS:
            raise SelectError(
                f"--first-seed {self.first_seed} with --trials {self.trials}: selection layouts must lie in "
                f"{VALIDATION_SEEDS.start}-{VALIDATION_SEEDS.stop - 1} "
                f"({FIRST_ROLLOUT_SEED}-{FIRST_VALIDATION_SEED - 1} are the evaluation's, where the chosen policy is "
                "measured; "
                f"{FIRST_CORRECTION_SEED} and up the corrections', which later rounds train on)"
            )
        object.__setattr__(self, "execution", self.rollout_config(self.tasks[0]).execution)  # it checks the rest

    def rollout_config(self, task: str) -> RolloutConfig:
        return RolloutConfig(
            task=task,
            trials=self.trials,
            first_seed=self.first_seed,
            max_duration_s=self.max_duration_s,
            execution=self.execution,
            decay=self.decay,
            latency_ms=self.latency_ms,
            jpeg_quality=self.jpeg_quality,
        )
