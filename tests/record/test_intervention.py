"""Intervention episodes (record/intervention.py): the lead-in, the takeover in metadata and events, the trim."""

import numpy as np

from magvla_data.record.curation import Curation
from magvla_data.record.episode import EpisodeOrigin
from magvla_data.record.intervention import InterventionEpisode, Takeover
from magvla_data.record.reader import read_episode
from magvla_data.record.session import Session
from magvla_data.record.streams import LeadInBuffer
from magvla_data.rig.interfaces import CameraFrame
from magvla_data.sim.rig import SimRigConfig

S = 1_000_000_000


def _episode(tmp_path, operator_s: float) -> tuple[Session, int]:
    session = Session.open(tmp_path / "RAW2", owner="test")
    buffer = LeadInBuffer(1.0)
    for k in range(60):  # 2 s of the policy's control; the buffer keeps the last second
        t = k * S // 30
        for arm in ("left", "right"):
            buffer.json(f"/manipulator/{arm}", {"host_ns": t, "seq": k})
        buffer.frame(CameraFrame(t, k, np.full((24, 32, 3), k, np.uint8)))
    takeover = Takeover(2 * S, "stall", "no progress for 4 s", ("left", "right"), "RUN")
    origin = EpisodeOrigin.simulated(SimRigConfig(task="B", seed=20001), "scripted:careful", 0)
    episode = InterventionEpisode(session, buffer, takeover, origin, 85, with_ground_truth=False, seed=20001)
    assert 0.95 < episode.takeover_s < 1.05
    for k in range(round(operator_s * 30)):  # the operator's part
        episode.sink.frame(CameraFrame(2 * S + k * S // 30, 100 + k, np.zeros((24, 32, 3), np.uint8)))
    entry = episode.finish("complete", None, 2 * S + round(operator_s * S), summary={"operator_success": True})
    session.close()
    return session, entry.index


def test_the_takeover_is_in_the_metadata_events_and_summary_and_the_lead_in_is_trimmed(tmp_path) -> None:
    session, index = _episode(tmp_path, operator_s=3.0)
    raw = read_episode(session.path_of(session.episodes[index]))
    takeover = raw.meta["takeover"]
    assert raw.meta["intervention"] is True and takeover["trigger"] == "stall" and takeover["policy"] == "RUN"
    assert takeover["arms"] == ["left", "right"] and 0.95 < takeover["at_s"] < 1.05
    assert [e["kind"] for e in raw.topics["/events"]] == ["episode_start", "takeover", "episode_end"]
    lead_in = [f for f in raw.frames if f.host_ns < 2 * S]
    assert 25 <= len(lead_in) <= 31  # the last second of the policy's frames
    assert raw.end is not None and raw.end["summary"]["takeover_s"] == takeover["at_s"]
    assert raw.end["summary"]["operator_success"] is True
    state = Curation.load(tmp_path / "RAW2").state(index)
    assert state.trim is not None and abs(state.trim[0] - takeover["at_s"]) < 1e-6  # only the operator's part


def test_a_short_correction_is_kept_whole(tmp_path) -> None:
    _, index = _episode(tmp_path, operator_s=0.2)
    assert Curation.load(tmp_path / "RAW2").state(index).trim is None
