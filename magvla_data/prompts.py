"""The 70 language prompts: 10 action expressions x 7 target-region descriptions (paper, Data collection).

Each target description belongs to one task (A: 3, B: 2, C: 2), so every prompt is tied to its task:
A has 30 prompts, B 20, C 20. The list is fixed and ordered (``PROMPTS``); an episode's prompt is drawn from its
task's prompts with a generator seeded by (seed, episode key), so a rebuild gives the same assignment.
``held_out_prompts`` picks, per task, variants that training never sees (``build-dataset --holdout-prompts K``):
validation and test episodes then use only those, which measures robustness to unseen wording.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from magvla_data.errors import BadInput

ACTIONS: tuple[str, ...] = (
    "Push the cargo into {target}.",
    "Use the microrobot to move the cargo to {target}.",
    "Transport the cargo to {target}.",
    "Guide the cargo along the channel into {target}.",
    "Engage the cargo with the microrobot and deliver it to {target}.",
    "Steer the microrobot to push the cargo towards {target}.",
    "Bring the cargo to {target}.",
    "Move the cargo through the vessel to {target}.",
    "Carry the cargo with the magnetic microrobot into {target}.",
    "Deliver the cargo to {target} using both magnets.",
)
TARGETS: dict[str, tuple[str, ...]] = {
    "A": ("the upper-right outlet", "the goal region after the gentle bend", "the right-hand target zone"),
    "B": ("the top outlet", "the goal region after the right-angle turn"),
    "C": ("the upper-left pocket", "the goal region past the sharp turn"),
}


@dataclass(frozen=True)
class Prompt:
    index: int  # position in PROMPTS (0..69)
    task: str
    text: str


def _all_prompts() -> tuple[Prompt, ...]:
    out: list[Prompt] = []
    for task, targets in TARGETS.items():
        for target in targets:
            for action in ACTIONS:
                out.append(Prompt(len(out), task, action.format(target=target)))
    return tuple(out)


PROMPTS: tuple[Prompt, ...] = _all_prompts()


def prompts_for(task: str) -> tuple[Prompt, ...]:
    if task not in TARGETS:
        raise BadInput(f"unknown task {task!r}; choose one of {', '.join(TARGETS)}")
    return tuple(p for p in PROMPTS if p.task == task)


def _rng(seed: int, key: str) -> np.random.Generator:
    digest = hashlib.sha256(f"{seed}:{key}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def held_out_prompts(task: str, count: int, seed: int) -> frozenset[int]:
    """Indices of ``count`` prompts of ``task`` kept out of training."""
    pool = prompts_for(task)
    if not 0 <= count < len(pool):
        raise BadInput(f"--holdout-prompts must be in 0..{len(pool) - 1} for task {task}, got {count}")
    chosen = _rng(seed, f"holdout-{task}").choice(len(pool), size=count, replace=False)
    return frozenset(pool[int(i)].index for i in chosen)


def assign_prompt(task: str, episode_key: str, seed: int, split: str = "train", holdout: int = 0) -> Prompt:
    """The prompt of one episode: train episodes avoid held-out variants, val/test use only them (if any)."""
    pool = prompts_for(task)
    held = held_out_prompts(task, holdout, seed) if holdout else frozenset()
    if held:
        pool = tuple(p for p in pool if (p.index in held) == (split != "train"))
    return pool[int(_rng(seed, episode_key).integers(len(pool)))]
