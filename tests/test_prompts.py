import re
from pathlib import Path

import pytest

from magvla_data.prompts import PROMPTS, TARGETS, assign_prompt, held_out_prompts, prompts_for

DOC = Path(__file__).resolve().parents[1] / "docs" / "prompts.md"


def test_seventy_distinct_prompts_each_tied_to_its_task() -> None:
    assert len(PROMPTS) == 70 and len({p.text for p in PROMPTS}) == 70
    assert [len(prompts_for(t)) for t in "ABC"] == [30, 20, 20]
    for p in PROMPTS:
        assert any(target in p.text for target in TARGETS[p.task])
        assert not any(target in p.text for t, ts in TARGETS.items() if t != p.task for target in ts)


def test_docs_list_exactly_the_prompts() -> None:
    rows = re.findall(r"^\| (\d+) \| ([ABC]) \| (.+) \|$", DOC.read_text(), flags=re.M)
    assert [(int(i), t, text) for i, t, text in rows] == [(p.index, p.task, p.text) for p in PROMPTS]


def test_assignment_is_deterministic_and_seeded() -> None:
    a = [assign_prompt("B", f"s/e{i}", seed=0).index for i in range(30)]
    assert a == [assign_prompt("B", f"s/e{i}", seed=0).index for i in range(30)]
    assert a != [assign_prompt("B", f"s/e{i}", seed=1).index for i in range(30)]
    assert len(set(a)) > 5


def test_holdout_keeps_variants_out_of_training_only() -> None:
    held = held_out_prompts("A", 3, seed=0)
    assert len(held) == 3
    train = {assign_prompt("A", f"s/e{i}", 0, "train", holdout=3).index for i in range(200)}
    test = {assign_prompt("A", f"s/e{i}", 0, "test", holdout=3).index for i in range(200)}
    assert not train & held and test == held
    with pytest.raises(ValueError, match="holdout-prompts"):
        held_out_prompts("C", 20, seed=0)
