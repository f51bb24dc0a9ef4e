"""Episode-level train / val / test split, stratified by task and seeded (the paper's 60:9:6)."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from magvla_data.errors import BadInput

SPLITS = ("train", "val", "test")


def parse_ratio(text: str) -> tuple[int, int, int]:
    try:
        parts = tuple(int(p) for p in text.split(":"))
    except ValueError:
        raise BadInput(f"--split {text!r}: expected three integers like 60:9:6") from None
    if len(parts) != 3 or min(parts) < 1:
        raise BadInput(f"--split {text!r}: expected three positive integers like 60:9:6")
    return parts[0], parts[1], parts[2]


def split_counts(n: int, ratio: tuple[int, int, int]) -> tuple[int, int, int]:
    """Episodes per split; every split gets at least one (e.g. 12 -> 10/1/1, 75 at 60:9:6 -> 60/9/6)."""
    if n < 3:
        raise BadInput(f"{n} episode(s) cannot make train, val and test splits; record at least 3")
    total = sum(ratio)
    val = max(1, round(n * ratio[1] / total))
    test = max(1, round(n * ratio[2] / total))
    while n - val - test < 1:
        if val >= test and val > 1:
            val -= 1
        else:
            test -= 1
    return n - val - test, val, test


def stratified_split(keys: list[str], tasks: list[str], ratio: tuple[int, int, int], seed: int) -> dict[str, str]:
    """Map each episode key to a split: the split sizes are exact, each task is spread in proportion."""
    n_train, n_val, n_test = split_counts(len(keys), ratio)
    by_task: dict[str, list[str]] = defaultdict(list)
    for key, task in sorted(zip(keys, tasks, strict=True)):
        by_task[task].append(key)
    rng = np.random.default_rng(seed)
    for task in sorted(by_task):
        order = rng.permutation(len(by_task[task]))
        by_task[task] = [by_task[task][i] for i in order]
    remaining = {t: len(v) for t, v in by_task.items()}
    assignment: dict[str, str] = {}
    for split, count in (("val", n_val), ("test", n_test)):
        # largest-remainder allocation of this split's episodes to the tasks, in proportion to their size
        total = len(keys)
        ideal = {t: len(by_task[t]) * count / total for t in by_task}
        take = {t: min(int(ideal[t]), remaining[t] - 1 if remaining[t] > 1 else remaining[t]) for t in by_task}
        short = count - sum(take.values())
        for t in sorted(by_task, key=lambda t: (ideal[t] - int(ideal[t]), remaining[t]), reverse=True):
            if short == 0:
                break
            if remaining[t] - take[t] > 0:
                take[t] += 1
                short -= 1
        for t in sorted(by_task):  # still short: any task with episodes left
            while short > 0 and remaining[t] - take[t] > 0:
                take[t] += 1
                short -= 1
        for t, k in take.items():
            start = len(by_task[t]) - remaining[t]
            for key in by_task[t][start : start + k]:
                assignment[key] = split
            remaining[t] -= k
    for t, pool in by_task.items():
        for key in pool[len(pool) - remaining[t] :]:
            assignment[key] = "train"
    assert sum(v == "train" for v in assignment.values()) == n_train
    return assignment
