"""One episode lifecycle (record/episode.py) for every recorder: start, frames, abort, end, abandon, a full disk."""

import errno
import json
from pathlib import Path

import numpy as np
import pytest

from magvla_data.record.episode import EpisodeOrigin, RecordingEpisode
from magvla_data.record.reader import read_episode
from magvla_data.record.session import Session
from magvla_data.record.writer import EPISODE_META_KEYS, DiskFullError
from magvla_data.rig.config import load_rig_config
from magvla_data.rig.interfaces import CameraFrame
from magvla_data.sim.rig import SimRigConfig

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"
ORIGINS = {
    "sim": lambda: EpisodeOrigin.simulated(SimRigConfig(task="C", seed=4), "scripted:careful", 0),
    "hardware": lambda: EpisodeOrigin.hardware(load_rig_config(EXAMPLE), "B", "ana"),
}


def _frame(host_ns: int) -> CameraFrame:
    return CameraFrame(host_ns, host_ns // 33_000_000, np.full((96, 128, 3), 80, np.uint8))


@pytest.mark.parametrize("kind", sorted(ORIGINS))
def test_an_episode_goes_from_a_recording_entry_to_a_finished_file(tmp_path: Path, kind: str) -> None:
    origin = ORIGINS[kind]()
    session = Session.open(tmp_path / "RAW", backend="hardware" if kind == "hardware" else "sim", owner="test")
    episode = RecordingEpisode(session, origin, 1_000_000_000, seed=4 if kind == "sim" else None,
                               start_detail={"why": "test"})  # fmt: skip
    assert session.episodes[0].status == "recording"  # in the manifest before the first byte of data
    for k in range(5):
        episode.sink.frame(_frame(1_000_000_000 + k * 33_333_333))
    episode.camera_stalls = 1
    entry = episode.finish("complete", None, 3_500_000_000, summary={"frames_seen": 5})
    session.close()
    assert entry.status == "complete" and entry.frames == 5 and entry.duration_s == pytest.approx(2.5)
    manifest = json.loads((tmp_path / "RAW" / "session.json").read_text())["episodes"][0]
    assert manifest["status"] == "complete" and manifest["summary"] == {"frames_seen": 5}
    raw = read_episode(tmp_path / "RAW" / "episode_000000.mcap")
    assert list(raw.meta) == EPISODE_META_KEYS  # every field, in the documented order
    assert raw.meta["backend"] == origin.backend and raw.meta["task"] == origin.task
    assert raw.meta["operator"] == origin.operator and raw.meta["um_per_tick"] == origin.um_per_tick
    assert raw.meta["start_host_ns"] == 1_000_000_000 and raw.meta["episode_index"] == 0
    assert raw.end is not None and raw.end["camera_stalls"] == 1 and raw.end["frames"] == 5
    events = raw.topics["/events"]
    # nothing at all was recorded between the last frame (1.13 s) and the end (3.5 s): a stall, on the record
    assert [e["kind"] for e in events] == ["episode_start", "stall", "episode_end"]
    assert events[0]["detail"]["why"] == "test" and events[0]["detail"]["task"] == origin.task
    assert events[1]["detail"]["duration_s"] == pytest.approx(2.367, abs=1e-3) and raw.end["stalls"] == 1
    assert events[2]["detail"] == {"status": "complete", "reason": None}


def test_the_origins_record_their_clocks() -> None:
    sim = ORIGINS["sim"]().clock_offsets
    hw = ORIGINS["hardware"]().clock_offsets
    assert sim["master_clock"] == "simulated" and sim["sim_minus_master_ns"] == 0
    assert hw["master_clock"] == "time.monotonic_ns" and hw["camera_clock"] == "CLOCK_MONOTONIC"
    real = EpisodeOrigin.simulated(SimRigConfig(), "scripted:x", 5, realtime=True, sim_minus_master_ns=-7)
    assert real.backend == "sim-realtime" and real.clock_offsets["sim_minus_master_ns"] == -7


def test_an_aborted_episode_keeps_its_reason_in_the_events_and_the_end_record(tmp_path: Path) -> None:
    session = Session.open(tmp_path / "RAW", owner="test")
    episode = RecordingEpisode(session, ORIGINS["sim"](), 0, seed=4)
    episode.sink.frame(_frame(10))
    episode.abort(20, "left manipulator lost")
    episode.finish("aborted", "left manipulator lost", 30)
    session.close()
    raw = read_episode(tmp_path / "RAW" / "episode_000000.mcap")
    assert raw.status == "aborted" and raw.end is not None and raw.end["reason"] == "left manipulator lost"
    assert [e["kind"] for e in raw.topics["/events"]] == ["episode_start", "abort", "episode_end"]


def test_an_abandoned_episode_stays_recording_and_is_recovered(tmp_path: Path) -> None:
    session = Session.open(tmp_path / "RAW", owner="test")
    episode = RecordingEpisode(session, ORIGINS["sim"](), 0, seed=4)
    for k in range(3):
        episode.sink.frame(_frame(k * 33_333_333))
    episode.sink.close()  # the frames reach the file
    episode.writer._sync()  # and the disk, as the writer does every 0.5 s
    episode.abandon()
    assert session.episodes[0].status == "recording"
    session.close()
    reopened = Session.open(tmp_path / "RAW", owner="test")  # a recorder that died: the next open recovers it
    assert reopened.episodes[0].status == "recovered" and reopened.episodes[0].frames == 3
    reopened.close()


def test_an_episode_killed_before_its_first_message_reached_the_disk_is_recovered_empty(tmp_path: Path) -> None:
    """A recorder killed within its first flush interval (the episode started 5 s into the master clock): the file
    holds its metadata and no message; recovery gives an empty episode of 0 s, never a negative length that the
    session would then refuse to read."""
    session = Session.open(tmp_path / "RAW", owner="test")
    episode = RecordingEpisode(session, ORIGINS["sim"](), 5_000_000_000, seed=4)
    episode.abandon()
    session.close()
    reopened = Session.open(tmp_path / "RAW", owner="test")
    [entry] = reopened.episodes
    assert (entry.status, entry.frames, entry.duration_s) == ("recovered", 0, 0.0)
    reopened.close()
    assert Session.open(tmp_path / "RAW").episodes[0].end_host_ns == 5_000_000_000  # and the manifest reads again


def test_a_disk_that_fills_at_the_end_leaves_the_episode_recoverable(tmp_path: Path, monkeypatch) -> None:
    session = Session.open(tmp_path / "RAW", owner="test")
    episode = RecordingEpisode(session, ORIGINS["sim"](), 0, seed=4)
    episode.sink.frame(_frame(0))

    def full(_end: dict) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(episode.writer, "close", full)
    with pytest.raises(DiskFullError, match="episode_000000.mcap"):
        episode.finish("complete", None, 1_000_000)
    entry = session.episodes[0]
    assert entry.status == "recording" and entry.reason == "the disk filled up while recording"
    session.close()
