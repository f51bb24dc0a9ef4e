"""The phase labels in LeRobot's language columns (magvla_data/dataset/language.py), read back by LeRobot's own
loader, resolver and renderer."""

from pathlib import Path

import numpy as np

from magvla_data.dataset.language import PHASE_SUBTASKS, subtask_rows


def test_an_episode_gets_one_subtask_row_where_each_phase_begins() -> None:
    times = np.arange(6) / 10
    rows = subtask_rows(times, np.array([0, 0, 0, 1, 1, 1]))
    assert [(r["content"], r["timestamp"], r["style"]) for r in rows] == [
        (PHASE_SUBTASKS[0], 0.0, "subtask"),
        (PHASE_SUBTASKS[1], float(np.float32(0.3)), "subtask"),
    ]
    assert [r["content"] for r in subtask_rows(times[:2], np.array([0, 0]))] == [PHASE_SUBTASKS[0]]


def test_lerobot_loads_resolves_and_renders_the_phases_of_a_built_split(sim_ds: Path) -> None:
    import json

    from lerobot.configs.recipe import MessageTurn, TrainingRecipe
    from lerobot.datasets.language import LANGUAGE_EVENTS, LANGUAGE_PERSISTENT
    from lerobot.datasets.language_render import active_at, render_sample
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    info = json.loads((sim_ds / "train" / "meta" / "info.json").read_text())
    assert info["features"][LANGUAGE_PERSISTENT]["dtype"] == "language"
    ds = LeRobotDataset("magvla/train", root=sim_ds / "train", video_backend="pyav")
    recipe = TrainingRecipe(
        messages=[
            MessageTurn(role="user", content="${task}", stream="high_level"),
            MessageTurn(role="assistant", content="${subtask}", stream="high_level", target=True),
        ]
    )
    seen = set()
    for i in range(len(ds)):
        row = ds.hf_dataset[i]
        t, phase = float(row["timestamp"]), int(np.asarray(row["phase"]).reshape(-1)[0])
        active = active_at(t, persistent=row[LANGUAGE_PERSISTENT], style="subtask")
        assert active is not None and active["content"] == PHASE_SUBTASKS[phase], (i, t, phase, active)
        assert row[LANGUAGE_EVENTS] == []
        seen.add(phase)
    assert seen == {0, 1}, "the split has both phases"
    sample = ds[len(ds) - 1]
    rendered = render_sample(
        recipe=recipe,
        persistent=sample[LANGUAGE_PERSISTENT],
        events=sample[LANGUAGE_EVENTS],
        t=float(sample["timestamp"]),
        sample_idx=0,
        task=sample["task"],
    )
    assert rendered is not None
    assert [m["content"] for m in rendered["messages"]] == [sample["task"], PHASE_SUBTASKS[int(sample["phase"])]]
