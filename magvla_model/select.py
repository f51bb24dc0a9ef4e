"""Closed-loop selection: which checkpoint of which run to deploy, chosen by rollouts on validation layouts.

Offline validation does not tell policies apart in closed loop (docs/results.md: two training seeds with alike
val RMSE transported in 90 and 55 % of the same trials). ``select`` rolls every candidate out on the simulated rig
on layouts kept for it — seeds 13000-19999, never a recorded layout, an evaluation layout (10000-12999, where the
chosen policy is then measured) or a corrections layout (20000 and up, which later rounds train on) — and ranks the
candidates by mean transport success over the tasks, then mean approach success, then the mean of the tasks'
median transport times (faster first), then the later training step.

    candidates([RUN_S0, RUN_S1])                 every checkpoint of both runs (RUN/checkpoints/step-*/policy)
    candidates([RUN], steps=(3000, 5000))        two of them
    select(cands, SelectConfig(trials=10), jobs=2)   -> {"candidates": [...ranked...], "selected": {...}}

Each rollout is one (candidate, task) job; with ``jobs`` > 1 the jobs run in that many processes (one torch
thread each). Rollouts are deterministic, so the ranking does not depend on ``jobs``, nor on whether some rollouts
come from an interrupted selection's progress file (``SelectProgress``).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from magvla_data.atomic import write_atomic
from magvla_model.evaluate import policy_dir
from magvla_model.rollout import rollout
from magvla_model.rollout_config import SelectConfig, SelectError

_STEP = re.compile(r"step-\d+")


@dataclass(frozen=True)
class Candidate:
    """One policy to try.

    Args:
        name: ``RUN@step-NNNNNN`` for a checkpoint, the run's folder name for its final policy.
        path: The saved policy folder.
        step: The checkpoint's training step (None: a run's final policy or a saved policy folder).
    """

    name: str
    path: Path
    step: int | None = None


def candidates(runs: Sequence[Path], steps: Sequence[int] | None = None) -> list[Candidate]:
    """Each run's checkpoints (``RUN/checkpoints/step-*/policy``; only ``steps`` when given), or the run's final
    policy (or the saved policy folder itself) when it has none."""
    found: list[Candidate] = []
    for run in map(Path, runs):
        ckpts = [  # a checkpoint being written (step-NNNNNN.partial, RunDir.checkpoint) is not one yet
            c for c in sorted((run / "checkpoints").glob("step-*/policy/config.json")) if _STEP.fullmatch(c.parts[-3])
        ]
        if not ckpts:
            if steps:
                raise SelectError(f"{run}: has no checkpoints (RUN/checkpoints/step-*/policy) to pick steps from")
            try:
                found.append(Candidate(run.name, policy_dir(run)))
            except FileNotFoundError as exc:
                raise SelectError(str(exc)) from None
            continue
        by_step = {int(c.parent.parent.name.removeprefix("step-")): c.parent for c in ckpts}
        missing = sorted(set(steps or ()) - set(by_step))
        if missing:
            have = ", ".join(map(str, sorted(by_step)))
            raise SelectError(f"{run}: no checkpoint at step {', '.join(map(str, missing))} (it has {have})")
        for step, path in sorted(by_step.items()):
            if not steps or step in steps:
                found.append(Candidate(f"{run.name}@step-{step:06d}", path, step))
    names = [c.name for c in found]
    if len(set(names)) != len(names):  # two runs with one folder name: name them by path instead
        found = [replace(c, name=str(c.path)) for c in found]
    if not found:
        raise SelectError("no candidates: give one or more run folders")
    return found


@dataclass
class Scored:
    """A candidate's validation rollouts: per task the rollout summary without its per-trial details, plus each
    trial's seed, success and failure kind (``trials``)."""

    candidate: Candidate
    tasks: dict[str, dict[str, Any]] = field(default_factory=dict)

    def mean(self, key: str) -> float:
        return sum(s[key] for s in self.tasks.values()) / len(self.tasks)

    def median_time_s(self) -> float:
        """Mean of the tasks' median transport times, s (inf where a task transported nothing)."""
        times = [s["median_transport_time_s"] for s in self.tasks.values()]
        return float("inf") if None in times else sum(times) / len(times)

    def key(self) -> tuple[float, float, float, int]:
        """The ranking key, larger first: transport, approach, faster, later step."""
        step = self.candidate.step if self.candidate.step is not None else -1
        return (self.mean("transport_success_rate"), self.mean("approach_success_rate"), -self.median_time_s(), step)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.candidate.name,
            "path": str(self.candidate.path),
            "step": self.candidate.step,
            "transport_success_rate": round(self.mean("transport_success_rate"), 6),
            "approach_success_rate": round(self.mean("approach_success_rate"), 6),
            "median_transport_time_s": None if self.median_time_s() == float("inf") else self.median_time_s(),
            "tasks": self.tasks,
        }


def compact(summary: dict[str, Any]) -> dict[str, Any]:
    """A rollout summary without its configuration and per-trial records, plus each trial's outcome."""
    kept = {k: v for k, v in summary.items() if k not in ("config", "results", "inference_ms", "task")}
    kept["inference_ms_p50"] = summary["inference_ms"].get("p50")
    kept["trials_detail"] = [
        {
            "seed": r["seed"],
            "approach": r["approach_success"],
            "transport": r["transport_success"],
            "failure": r["failure"],
        }
        for r in summary["results"]
    ]
    return kept


_LOADED: dict[str, Any] = {}  # this process's last policy: a candidate's tasks run one after another


def _policy(path: Path) -> Any:
    """The policy at ``path``, loaded once for consecutive jobs of one candidate (one policy held at a time)."""
    from magvla_model.policy import MagVLAPolicy

    if str(path) not in _LOADED:
        _LOADED.clear()
        _LOADED[str(path)] = MagVLAPolicy.from_pretrained(path)
    return _LOADED[str(path)]


def _job(path: Path, config: SelectConfig, task: str) -> dict[str, Any]:
    """One candidate on one task (a worker process's unit of work, or the caller's with ``jobs`` 1)."""
    return compact(rollout(_policy(path), config.rollout_config(task)))


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def select(
    cands: Sequence[Candidate],
    config: SelectConfig,
    jobs: int = 1,
    on_rollout: Callable[[Candidate, str, dict[str, Any]], None] | None = None,
    done: Mapping[tuple[str, str], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Every candidate on every task; returns ``{"config", "candidates": [ranked, best first], "selected"}``.

    ``on_rollout(candidate, task, compact_summary)`` is called as each rollout ends (in the order they end);
    ``done`` maps (policy path, task) to rollouts already made with this configuration (``SelectProgress``),
    which are not run again.
    """
    if jobs < 1:
        raise SelectError(f"--jobs must be >= 1, got {jobs}")
    scored = {c.name: Scored(c) for c in cands}
    work = []
    for c, task in ((c, t) for c in cands for t in config.tasks):
        if done is not None and (str(c.path), task) in done:
            scored[c.name].tasks[task] = done[str(c.path), task]
        else:
            work.append((c, task))

    def finished(c: Candidate, task: str, result: dict[str, Any]) -> None:
        scored[c.name].tasks[task] = result
        if on_rollout is not None:
            on_rollout(c, task, result)

    try:
        if jobs == 1 or len(work) <= 1:
            for c, task in work:
                finished(c, task, _job(c.path, config, task))
        else:
            workers = min(jobs, len(work), os.cpu_count() or 1)
            with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_one_thread) as pool:
                futures = {pool.submit(_job, c.path, config, task): (c, task) for c, task in work}
                for future in as_completed(futures):
                    finished(*futures[future], future.result())
    finally:
        _LOADED.clear()  # the last policy is not held after the selection
    ranked = sorted(scored.values(), key=Scored.key, reverse=True)
    for s in ranked:  # the tasks in the configuration's order, whatever order the jobs ended in
        s.tasks = {t: s.tasks[t] for t in config.tasks}
    table = [s.to_dict() for s in ranked]
    return {"config": asdict(config), "candidates": table, "selected": table[0]}


class SelectProgress:
    """``OUT.partial``: the rollouts of a selection so far, rewritten (atomically) as each one ends, so that an
    interrupted ``magvla select --out OUT`` goes on where it stopped instead of starting again.

    Args:
        out: The selection's result file; the progress lives beside it as ``OUT.partial``.
        config: The selection's configuration; progress made with another one is not reused (it is replaced).
    """

    def __init__(self, out: Path, config: SelectConfig) -> None:
        self.path = Path(out).with_name(Path(out).name + ".partial")
        self.config = json.loads(json.dumps(asdict(config)))
        self.rollouts: dict[tuple[str, str], dict[str, Any]] = {}

    def load(self) -> dict[tuple[str, str], dict[str, Any]]:
        """The rollouts saved with this configuration (empty: none, or another configuration's)."""
        if not self.path.is_file():
            return {}
        try:
            saved = json.loads(self.path.read_text())
            if saved["config"] == self.config:
                self.rollouts = {(r["path"], r["task"]): r["summary"] for r in saved["rollouts"]}
        except (ValueError, KeyError, TypeError) as exc:
            message = f"{self.path}: not a selection's progress file ({exc}); remove it to start again"
            raise SelectError(message) from None
        return dict(self.rollouts)

    def add(self, candidate: Candidate, task: str, summary: dict[str, Any]) -> None:
        self.rollouts[str(candidate.path), task] = summary
        rollouts = [{"path": p, "task": t, "summary": s} for (p, t), s in self.rollouts.items()]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(self.path, json.dumps({"config": self.config, "rollouts": rollouts}))

    def finish(self) -> None:
        """The result is written: the progress is no longer needed."""
        self.path.unlink(missing_ok=True)
