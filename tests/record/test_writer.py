"""The raw episode file matches the schema written in the writer's docstring."""

import json
from pathlib import Path

import numpy as np
import pytest

import magvla_data.record.writer as writer_module
from magvla_data.record.reader import read_episode
from magvla_data.record.sim_recorder import SimRecordConfig, record_sim_session
from magvla_data.record.writer import EPISODE_META_KEYS, EpisodeWriter
from magvla_data.rig.interfaces import CameraFrame


def _doc_table(title: str) -> list[list[str]]:
    doc = writer_module.__doc__ or ""
    lines = doc.split(f"\n{title}\n", 1)[1].split("\n\n", 1)[0].splitlines()
    return [line.split() for line in lines[1:]]  # skip the header row


DOC_TOPICS = {row[0]: (row[1], row[2], row[3:]) for row in _doc_table("TOPICS")}
DOC_METADATA = {row[0]: row[1:] for row in _doc_table("METADATA")}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("raw") / "session"
    record_sim_session(out, SimRecordConfig(task="B", episodes=1, seed=2, max_duration_s=3.0))
    return out / "episode_000000.mcap"


def test_docstring_tables_agree_with_the_code() -> None:
    json_topics = {t: v for t, v in DOC_TOPICS.items() if v[1] == "jsonschema"}
    assert set(json_topics) == set(writer_module.TOPIC_SCHEMAS)
    for topic, (schema, _, fields) in json_topics.items():
        assert writer_module.TOPIC_SCHEMAS[topic] == schema
        assert fields == list(writer_module.JSON_SCHEMAS[schema])
    assert DOC_METADATA["magvla.episode"] == writer_module.EPISODE_META_KEYS
    assert DOC_METADATA["magvla.episode_end"] == writer_module.EPISODE_END_KEYS


def test_recorded_file_matches_the_documented_schema(recorded: Path) -> None:
    episode = read_episode(recorded)
    assert episode.complete and episode.status == "timeout"  # 3 s: ended by --max-duration
    assert set(episode.schemas) == set(DOC_TOPICS)
    for topic, (schema, encoding, fields) in DOC_TOPICS.items():
        name, message_encoding = episode.schemas[topic]
        assert name == schema
        assert message_encoding == ("protobuf" if encoding == "protobuf" else "json")
        if encoding == "jsonschema":
            messages = episode.topics[topic]
            assert messages, topic
            for msg in messages[:50]:
                assert list(msg) == fields, topic
    assert set(episode.meta) == set(DOC_METADATA["magvla.episode"])
    assert episode.end is not None and set(episode.end) == set(DOC_METADATA["magvla.episode_end"])
    assert episode.meta["position_unit"] == "tick" and episode.meta["um_per_tick"] == 1.0
    assert episode.meta["task"] == "B" and episode.meta["seed"] == 2


def test_streams_have_their_native_rates_and_monotonic_times(recorded: Path) -> None:
    episode = read_episode(recorded, with_frames=False)
    duration_s = 3.0
    assert len(episode.frames) == pytest.approx(30 * duration_s, abs=1)
    assert len(episode.topics["/haptic/left"]) == pytest.approx(120 * duration_s, abs=2)
    assert len(episode.topics["/manipulator/left"]) == pytest.approx(40 * duration_s, abs=2)
    assert len(episode.topics["/sim/ground_truth"]) == pytest.approx(120 * duration_s, abs=2)  # at control ticks
    for topic in ("/haptic/left", "/manipulator/right", "/sim/ground_truth"):
        t = np.array([m["host_ns"] for m in episode.topics[topic]])
        assert (np.diff(t) > 0).all(), topic
    seqs = [f.seq for f in episode.frames]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))


def test_frames_roundtrip_as_jpeg(recorded: Path) -> None:
    episode = read_episode(recorded)
    image = episode.frames[10].decode()
    assert image.shape == (960, 1280, 3) and image.dtype == np.uint8
    assert episode.frames[10].device_ns == pytest.approx(episode.frames[10].host_ns, abs=1)


def test_writer_refuses_to_overwrite_and_requires_metadata(tmp_path: Path) -> None:
    meta = {k: 0 for k in EPISODE_META_KEYS} | {"software_version": "x"}
    path = tmp_path / "e.mcap"
    EpisodeWriter(path, meta).abandon()
    with pytest.raises(FileExistsError):
        EpisodeWriter(path, meta)
    with pytest.raises(ValueError, match="lacks task"):
        EpisodeWriter(tmp_path / "f.mcap", {k: v for k, v in meta.items() if k != "task"})


def test_writer_fsyncs_at_least_every_half_second_of_episode_time(tmp_path: Path, monkeypatch) -> None:
    syncs: list[int] = []
    meta = {k: 0 for k in EPISODE_META_KEYS} | {"software_version": "x", "task": "A", "um_per_tick": 1.0}
    meta |= {"rig_config": None, "clock_offsets": None}
    w = EpisodeWriter(tmp_path / "e.mcap", meta)
    original = w._sync
    state = {"t": 0}

    def spy() -> None:
        syncs.append(state["t"])
        original()

    monkeypatch.setattr(w, "_sync", spy)
    image = np.zeros((96, 128, 3), np.uint8)
    for i in range(90):  # 3 s at 30 Hz
        state["t"] = round(i * 1e9 / 30)
        w.write_frame(CameraFrame(host_ns=state["t"], seq=i, image=image))
    gaps = np.diff([0, *syncs, state["t"]]) / 1e9
    assert gaps.max() <= 0.5 + 1 / 30
    w.close(
        {
            "status": "complete",
            "reason": None,
            "end_host_ns": 0,
            "frames": 90,
            "dropped_frames": 0,
            "camera_stalls": 0,
            "stalls": 0,
            "summary": {},
        }
    )
    assert json.loads(json.dumps(read_episode(tmp_path / "e.mcap").end))["frames"] == 90


def test_log_time_is_on_the_wall_clock_and_metadata_is_plain_text(recorded: Path) -> None:
    """Foxglove shows real dates (format 2); the master clock stays in the messages and in what the reader gives."""
    from mcap.reader import make_reader

    with open(recorded, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        first = next(reader.iter_messages(topics=["/manipulator/left"]))
    assert meta["magvla.episode"]["task"] == "B" and meta["magvla.episode"]["operator"].startswith("scripted")
    assert meta["magvla.episode"]["format_version"] == "2" and meta["magvla.episode_end"]["status"] == "timeout"
    assert meta["magvla.episode_end"]["reason"].startswith("--max-duration 3 s")  # text, not a JSON string
    host_ns = json.loads(first[2].data)["host_ns"]
    offset = json.loads(meta["magvla.episode"]["clock_offsets"])["wall_minus_master_ns"]
    assert first[2].log_time == host_ns + offset
    assert abs(first[2].log_time / 1e9 - __import__("time").time()) < 3600  # today, not 1970
    episode = read_episode(recorded, with_frames=False)
    assert episode.topics["/manipulator/left"][0]["host_ns"] == host_ns
    assert episode.frames[0].host_ns < 10**12  # the simulated master clock, not the wall clock
    assert episode.end is not None and episode.end["reason"].startswith("--max-duration")


def test_format_1_files_still_read(tmp_path: Path) -> None:
    """A file of format 1 (every metadata value JSON, log_time on the master clock) reads as before."""
    meta = {k: None for k in EPISODE_META_KEYS} | {
        "format_version": 1,
        "episode_index": 0,
        "task": "A",
        "operator": "me",
        "software_version": "0.1",
        "start_host_ns": 5_000,
        "clock_offsets": {"wall_minus_master_ns": 1_700_000_000_000_000_000},
    }
    w = EpisodeWriter(tmp_path / "old.mcap", meta)
    w.write_json(
        "/manipulator/left",
        {"host_ns": 6_000, "seq": 0, "device_time_s": None, "position_ticks": [1, 2], "busy": False},
    )
    w.close(
        {
            "status": "complete",
            "reason": None,
            "end_host_ns": 7_000,
            "frames": 0,
            "dropped_frames": 0,
            "camera_stalls": 0,
            "stalls": 0,
            "summary": None,
        }
    )
    from mcap.reader import make_reader

    with open(tmp_path / "old.mcap", "rb") as f:
        raw_meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert raw_meta["magvla.episode"]["task"] == '"A"'  # format 1 as it was written
    episode = read_episode(tmp_path / "old.mcap")
    assert episode.meta["task"] == "A" and episode.end == {
        "status": "complete",
        "reason": None,
        "end_host_ns": 7_000,
        "frames": 0,
        "dropped_frames": 0,
        "camera_stalls": 0,
        "stalls": 0,
        "summary": None,
    }
    assert episode.last_log_ns == 6_000


def test_metadata_round_trips_in_both_formats() -> None:
    from magvla_data.record.writer import decode_metadata, encode_metadata

    end = {"status": "complete", "reason": None, "frames": 3, "summary": {"a": [1, 2]}, "operator": "3"}
    encoded = encode_metadata(end, 2)
    assert encoded == {"status": "complete", "frames": "3", "summary": '{"a": [1, 2]}', "operator": "3"}
    assert decode_metadata(encoded, 2) == end  # "3" stays text for a text field; the None reason comes back
    assert decode_metadata(encode_metadata(end, 1), 1) == end
