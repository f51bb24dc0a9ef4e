"""Moving an episode's phase switch by hand (``magvla episodes switch``, the review page's drag).

    switch at S s ──► the first recorded frame at or after S ──► episode_NNNNNN.labels.override.json
                      {"ranges": [[0, k - 1, 0], [k, -1, 1]]}, written atomically under the session's curation
                      lock ──► the episode labelled again (``label_file``: the override applied, the sidecar
                      rewritten, the kept span honoured)

``at_s=None`` removes the override: the automatic labels again. Only finished episodes: the one a recorder is
writing is read-only. The recording itself never changes.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from magvla_data.atomic import temp_name, write_atomic
from magvla_data.labels.labeller import LabelerConfig, label_file
from magvla_data.labels.sidecar import EpisodeLabels, override_path
from magvla_data.record.curation import Curation, CurationError, curation_lock
from magvla_data.record.reader import read_episode
from magvla_data.record.session import FINISHED, Session


def switch_ranges(frame_s: np.ndarray, at_s: float) -> list[list[int]]:
    """The override's ranges for a switch at ``at_s`` (s from the episode start) over frames at ``frame_s``."""
    k = int(np.searchsorted(frame_s, at_s - 1e-9))
    if k >= len(frame_s):
        return [[0, -1, 0]]  # after the last frame: approach throughout
    if k == 0:
        return [[0, -1, 1]]
    return [[0, k - 1, 0], [k, -1, 1]]


def move_switch(root: Path, episode: int, at_s: float | None, config: LabelerConfig | None = None) -> EpisodeLabels:
    """Put episode ``episode``'s switch at ``at_s`` (None: back to the automatic one); returns its new labels.

    Raises CurationError (one line naming the session and the episode) for an episode that is missing, still
    being recorded, or a time outside it; DamagedEpisodeError for an episode that fails its integrity check.
    """
    root = Path(root)
    where = f"{root}: episode {episode}"
    session = Session.open(root, create=False)
    entry = next((e for e in session.episodes if e.index == episode), None)
    if entry is None:
        raise CurationError(f"{where}: no such episode")
    if entry.status not in FINISHED:
        raise CurationError(f"{where}: still being recorded; move its switch when it is finished")
    path = session.path_of(entry)
    override = override_path(path)
    with curation_lock(root):
        trim = Curation.load(root).state(episode).trim
        if at_s is None:
            override.unlink(missing_ok=True)
            return label_file(path, config or LabelerConfig(), expected_frames=entry.frames, trim=trim)
        if not math.isfinite(at_s) or not 0 <= at_s <= entry.duration_s + 1e-6:
            raise CurationError(
                f"{where}: a switch at {at_s:g} s is not inside the episode (0 to {entry.duration_s:.2f} s)"
            )
        recorded = read_episode(path, with_frames=False)
        start = int(recorded.meta.get("start_host_ns", 0) or 0)
        frame_s = (np.array([f.host_ns for f in recorded.frames], dtype=np.int64) - start) / 1e9
        # the new override is applied from a temp file and put in place right after the sidecar it made: a reader
        # never sees a switch in one that the other does not have for longer than a rename
        pending = temp_name(override, "pending")
        try:
            write_atomic(pending, json.dumps({"ranges": switch_ranges(frame_s, float(at_s))}))
            labels = label_file(path, config or LabelerConfig(), entry.frames, trim, override_file=pending)
            os.replace(pending, override)
        finally:
            pending.unlink(missing_ok=True)
        return labels
