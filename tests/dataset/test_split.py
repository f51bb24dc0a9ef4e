from collections import Counter

import pytest

from magvla_data.dataset.split import parse_ratio, split_counts, stratified_split


def test_paper_scale_split_is_exactly_60_9_6_and_stratified() -> None:
    keys = [f"s/episode_{i:06d}" for i in range(75)]
    tasks = ["ABC"[i % 3] for i in range(75)]
    split = stratified_split(keys, tasks, (60, 9, 6), seed=0)
    assert Counter(split.values()) == {"train": 60, "val": 9, "test": 6}
    per_task = Counter((tasks[i], split[k]) for i, k in enumerate(keys))
    for task in "ABC":
        assert (per_task[(task, "train")], per_task[(task, "val")], per_task[(task, "test")]) == (20, 3, 2)


def test_split_is_seeded() -> None:
    keys = [f"e{i}" for i in range(30)]
    tasks = ["AB"[i % 2] for i in range(30)]
    assert stratified_split(keys, tasks, (60, 9, 6), 1) == stratified_split(keys, tasks, (60, 9, 6), 1)
    assert stratified_split(keys, tasks, (60, 9, 6), 1) != stratified_split(keys, tasks, (60, 9, 6), 2)


@pytest.mark.parametrize(("n", "expected"), [(3, (1, 1, 1)), (12, (10, 1, 1)), (75, (60, 9, 6)), (150, (120, 18, 12))])
def test_every_split_gets_at_least_one_episode(n: int, expected: tuple[int, int, int]) -> None:
    assert split_counts(n, (60, 9, 6)) == expected


def test_too_few_episodes_and_bad_ratios_are_refused() -> None:
    with pytest.raises(ValueError, match="at least 3"):
        split_counts(2, (60, 9, 6))
    with pytest.raises(ValueError, match="three positive integers"):
        parse_ratio("60:9")
    with pytest.raises(ValueError, match="three integers"):
        parse_ratio("a:b:c")
