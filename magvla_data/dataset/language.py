"""The phase labels in LeRobot's own language columns, so that LeRobot's processors, visualiser and annotation tools
see them: each split's ``language_persistent`` holds one ``subtask`` row per phase of the episode (the approach from
the episode's first frame, the transport from its first transport frame), ``language_events`` is empty; magvla's
``phase`` feature stays as it is.

LeRobot 0.6.1's format (``lerobot.datasets.language``): ``language_persistent`` is, on every frame of an episode,
the same list of rows ``{role, content, style, timestamp, camera, tool_calls}``; the subtask active at time t is
the row of style ``subtask`` with the latest timestamp <= t (``language_render.active_at``). The columns are
written after LeRobot has written the split, as ``lerobot-annotate`` writes them: each data file rewritten with
one row group per episode (beside it, then renamed over it), and ``meta/info.json`` given the two features.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

PHASE_SUBTASKS = ("approach the cargo with the microrobot", "transport the cargo along the channel into the goal")


def subtask_rows(timestamps_s: np.ndarray, phases: np.ndarray) -> list[dict[str, Any]]:
    """An episode's persistent rows: one subtask row where each phase begins (in order)."""
    rows = []
    for k in range(len(phases)):
        if k == 0 or phases[k] != phases[k - 1]:
            rows.append(
                {
                    "role": "assistant",
                    "content": PHASE_SUBTASKS[int(phases[k])],
                    "style": "subtask",
                    "timestamp": float(np.float32(timestamps_s[k])),
                    "camera": None,
                    "tool_calls": None,
                }
            )
    return rows


def write_language_columns(split_root: Path) -> None:
    """Add ``language_persistent`` / ``language_events`` to every data file of the LeRobot split at ``split_root``."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from lerobot.datasets.io_utils import write_table_one_row_group_per_episode
    from lerobot.datasets.language import LANGUAGE_EVENTS, LANGUAGE_PERSISTENT, language_feature_info

    for path in sorted((split_root / "data").glob("chunk-*/file-*.parquet")):
        table = pq.read_table(path)
        episodes = table.column("episode_index").to_numpy()
        times = table.column("timestamp").to_numpy()
        phases = np.asarray(table.column("phase").to_pylist()).reshape(-1)
        persistent: list[list[dict[str, Any]]] = []
        for episode in np.unique(episodes):
            rows = np.flatnonzero(episodes == episode)
            persistent.extend([subtask_rows(times[rows], phases[rows])] * len(rows))
        table = table.append_column(LANGUAGE_PERSISTENT, pa.array(persistent))
        table = table.append_column(LANGUAGE_EVENTS, pa.array([[] for _ in range(table.num_rows)]))
        staged = path.with_name(path.name + ".language")
        write_table_one_row_group_per_episode(table, staged)
        os.replace(staged, path)
    info_path = split_root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"].update(language_feature_info())
    staged_info = info_path.with_name("info.json.language")
    staged_info.write_text(json.dumps(info, indent=4))
    os.replace(staged_info, info_path)
