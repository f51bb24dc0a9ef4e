"""Moving the switch by hand (magvla_data/labels/override.py): the override's ranges, refusals, the lock."""

from __future__ import annotations

from pathlib import Path

import pytest

from magvla_data.labels.override import move_switch, switch_ranges
from magvla_data.labels.sidecar import _override_labels
from magvla_data.record.curation import CurationError
from magvla_data.record.session import Session
from tests.synthetic import regular, write_episode


@pytest.mark.parametrize(
    ("at_s", "ranges"),
    [
        (1.0, [[0, 29, 0], [30, -1, 1]]),  # the frame at 1.0 s is the first of the transport
        (1.01, [[0, 30, 0], [31, -1, 1]]),  # the first frame at or after it
        (0.0, [[0, -1, 1]]),
        (9.0, [[0, -1, 0]]),  # after the last frame: no switch
    ],
)
def test_a_switch_time_becomes_the_first_frame_at_or_after_it(at_s: float, ranges: list) -> None:
    frame_s = regular(3.0)
    assert switch_ranges(frame_s, at_s) == ranges
    assert not isinstance(_override_labels({"ranges": ranges}, len(frame_s)), str)  # what the labeller accepts


def test_a_switch_outside_the_episode_or_in_flight_is_refused(tmp_path: Path) -> None:
    raw = tmp_path / "RAW"
    session = Session.open(raw)
    write_episode(session, "A", regular(3.0))
    entry = session.begin("A", 1, 0)  # an episode still being recorded
    for episode, at_s, why in (
        (0, -1.0, "is not inside the episode"),
        (0, float("nan"), "is not inside the episode"),
        (7, 1.0, "no such episode"),
        (entry.index, 1.0, "still being recorded"),
    ):
        with pytest.raises(CurationError, match=why):
            move_switch(raw, episode, at_s)
    assert not list(raw.glob("*.override.json")) and not list(raw.glob(".*pending*"))
