"""Closed-loop selection (magvla_model/select.py): candidates, the seed ranges, the ranking, the rollouts."""

import shutil
from pathlib import Path

import pytest

from magvla_model.rollout import rollout
from magvla_model.select import Candidate, Scored, SelectConfig, SelectError, candidates, compact, select


def test_the_candidates_are_each_checkpoint_or_else_the_final_policy(tiny_run: Path, tmp_path: Path) -> None:
    every = candidates([tiny_run])  # the fixture saves at steps 3 and 6
    assert [(c.name, c.step) for c in every] == [("RUN@step-000003", 3), ("RUN@step-000006", 6)]
    assert all((c.path / "config.json").is_file() and c.path.name == "policy" for c in every)
    assert [c.step for c in candidates([tiny_run], steps=[6])] == [6]
    with pytest.raises(SelectError, match=r"no checkpoint at step 4 \(it has 3, 6\)"):
        candidates([tiny_run], steps=[4])
    final = candidates([tiny_run / "policy"])
    assert final == [Candidate("policy", tiny_run / "policy", None)]
    with pytest.raises(SelectError, match="has no checkpoints"):
        candidates([tiny_run / "policy"], steps=[3])
    with pytest.raises(SelectError, match="not a training run"):
        candidates([tmp_path])
    other = tmp_path / "elsewhere" / "RUN"  # a second run with the same folder name: named by path instead
    shutil.copytree(tiny_run / "checkpoints" / "step-000003" / "policy", other / "checkpoints/step-000003/policy")
    both = candidates([tiny_run, other])
    assert len(both) == 3 and len({c.name for c in both}) == 3 and all("/" in c.name for c in both)
    (other / "checkpoints" / "step-000006.partial" / "policy").mkdir(parents=True)  # a checkpoint being written
    shutil.copy(other / "checkpoints/step-000003/policy/config.json", other / "checkpoints/step-000006.partial/policy")
    assert [c.step for c in candidates([other])] == [3]


@pytest.mark.parametrize(
    ("first_seed", "trials"),
    [(10_000, 10), (12_995, 10), (19_995, 10), (20_000, 1), (-1, 1)],
)
def test_selection_never_uses_an_evaluation_or_a_corrections_layout(first_seed: int, trials: int) -> None:
    with pytest.raises(SelectError, match="selection layouts must lie in 13000-19999"):
        SelectConfig(first_seed=first_seed, trials=trials)
    SelectConfig(first_seed=19_990, trials=10)  # the last ten are fine


def test_the_config_refuses_bad_tasks_and_rollout_options() -> None:
    with pytest.raises(SelectError, match="distinct tasks"):
        SelectConfig(tasks=("A", "A"))
    with pytest.raises(ValueError, match="--task must be one of A, B, C, got 'D'"):
        SelectConfig(tasks=("D",))
    with pytest.raises(SelectError, match="--trials must be >= 1"):
        SelectConfig(trials=0)
    with pytest.raises(ValueError, match="--ensemble-decay must be >= 0"):
        SelectConfig(decay=-1)


def _scored(name: str, step: int | None, *per_task: tuple[float, float, float | None]) -> Scored:
    tasks = {
        t: {"approach_success_rate": a, "transport_success_rate": s, "median_transport_time_s": m}
        for t, (a, s, m) in zip("ABC", per_task, strict=False)
    }
    return Scored(Candidate(name, Path(name), step), tasks)


def test_the_ranking_is_transport_then_approach_then_speed_then_the_later_step() -> None:
    pool = [
        _scored("slow", 1, (1.0, 0.9, 30.0), (1.0, 0.9, 30.0)),
        _scored("best", 1, (1.0, 1.0, 30.0), (0.9, 0.9, None)),  # mean transport 0.95 beats 0.9
        _scored("fast", 1, (1.0, 0.9, 10.0), (1.0, 0.9, 10.0)),
        _scored("engages", 1, (1.0, 0.9, 40.0), (1.0, 0.9, 40.0)),
        _scored("never", 2, (0.8, 0.9, 10.0), (0.8, 0.9, 10.0)),  # less approach, though fast and later
        _scored("later", 2, (1.0, 0.9, 10.0), (1.0, 0.9, 10.0)),  # ties with "fast" but trained longer
    ]
    ranked = [s.candidate.name for s in sorted(pool, key=Scored.key, reverse=True)]
    assert ranked == ["best", "later", "fast", "slow", "engages", "never"]
    assert pool[1].median_time_s() == float("inf") and pool[1].to_dict()["median_transport_time_s"] is None


def test_select_rolls_out_every_candidate_on_every_task_and_ranks_them(tiny_run: Path) -> None:
    config = SelectConfig(tasks=("C", "A"), trials=2, first_seed=13_000, max_duration_s=1.0)
    cands = candidates([tiny_run])
    seen: list[tuple[str, str]] = []
    from magvla_model.policy import MagVLAPolicy

    loads: list[Path] = []
    load = MagVLAPolicy.from_pretrained
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(MagVLAPolicy, "from_pretrained", lambda path: loads.append(path) or load(path))
        result = select(cands, config, on_rollout=lambda c, t, _s: seen.append((c.name, t)))
    assert loads == [c.path for c in cands]  # each candidate loaded once for both of its tasks
    assert sorted(seen) == sorted((c.name, t) for c in cands for t in "CA")
    table = result["candidates"]
    assert {c["name"] for c in table} == {c.name for c in cands} and result["selected"] == table[0]
    keys = [(c["transport_success_rate"], c["approach_success_rate"]) for c in table]
    assert keys == sorted(keys, reverse=True)
    for row in table:
        assert list(row["tasks"]) == ["C", "A"]  # the configuration's order
        for task, summary in row["tasks"].items():
            assert [t["seed"] for t in summary["trials_detail"]] == [13_000, 13_001]
            # the same numbers as magvla rollout of that policy on those layouts (rollouts are deterministic)
            direct = compact(rollout(MagVLAPolicy.from_pretrained(Path(row["path"])), config.rollout_config(task)))
            assert summary == direct | {"inference_ms_p50": summary["inference_ms_p50"]}
    assert result["config"]["tasks"] == ("C", "A") and result["config"]["first_seed"] == 13_000


@pytest.mark.slow
def test_select_in_worker_processes_gives_the_same_ranking(tiny_run: Path) -> None:
    config = SelectConfig(tasks=("B",), trials=1, max_duration_s=1.0)
    cands = candidates([tiny_run])

    def outcome(result: dict) -> list:
        return [
            (c["name"], c["tasks"]["B"]["trials_detail"], c["tasks"]["B"]["clipped_step_fraction"])
            for c in result["candidates"]
        ]

    assert outcome(select(cands, config, jobs=2)) == outcome(select(cands, config, jobs=1))
    with pytest.raises(SelectError, match="--jobs must be >= 1"):
        select(cands, config, jobs=0)
