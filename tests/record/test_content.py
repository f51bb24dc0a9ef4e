"""Malformed content in a valid MCAP file (every CRC fine): each bad message or metadata value is damage named with
its file, topic and field; the episode reads as damaged and no reader raises a traceback (validate.py)."""

import math
from pathlib import Path

import pytest

from cli.main import main
from magvla_data.record.reader import DamagedEpisodeError, RawEpisodeError, read_checked, read_episode
from magvla_data.record.session import Session
from tests.synthetic import regular, write_episode

GOOD_STATE = {"host_ns": 5, "seq": 1, "device_time_s": None, "position_ticks": [1.0, 2.0, 0.0], "busy": True}

BAD_MESSAGES = {
    "lacks-field": ("/manipulator/left", {k: v for k, v in GOOD_STATE.items() if k != "position_ticks"}),
    "null-position": ("/manipulator/left", GOOD_STATE | {"position_ticks": None}),
    "null-in-vector": ("/manipulator/right", GOOD_STATE | {"position_ticks": [1.0, None, 0.0]}),
    "string-seq": ("/manipulator/left", GOOD_STATE | {"seq": "7"}),
    "nan": ("/manipulator/left", GOOD_STATE | {"position_ticks": [math.nan, 1.0, 0.0]}),
    "short-vector": ("/manipulator/left", GOOD_STATE | {"position_ticks": [1.0]}),
    "bool-host": ("/manipulator/left", GOOD_STATE | {"host_ns": True}),
    "not-object": ("/manipulator/left", [1, 2, 3]),
    "event-null-kind": ("/events", {"host_ns": 5, "kind": None, "detail": {}}),
    "haptic-2d": ("/haptic/left", {"host_ns": 5, "seq": 1, "device_time_s": None, "position_mm": [1, 2], "buttons": 0}),
    "command-string": (
        "/command/left",
        {"host_ns": 5, "target_ticks": ["a", 1], "delta_ticks": [0, 0], "engaged": True},
    ),
}
BAD_ENDS = {
    "frames-string": {"frames": "90"},
    "status-unknown": {"status": "done"},
    "stalls-negative": {"stalls": -1},
    "summary-list": {"summary": [1]},
}


def _session(root: Path, messages=(), end=None) -> Path:
    raw = Session.open(root / "RAW")
    for task in "ABC":
        write_episode(raw, task, regular(2.0))
    write_episode(raw, "A", regular(2.0), extra_messages=list(messages), end_changes=end)
    return root / "RAW"


@pytest.mark.parametrize("case", sorted(BAD_MESSAGES))
def test_a_malformed_message_is_named_damage_and_left_out(tmp_path: Path, case: str) -> None:
    topic, payload = BAD_MESSAGES[case]
    raw = _session(tmp_path, [(topic, payload)])
    path = raw / "episode_000003.mcap"
    episode = read_episode(path, with_frames=False)
    assert all(m != payload for m in episode.topics.get(topic, []))  # left out
    problems = episode.problems()
    assert len(problems) == 1 and problems[0].startswith(f"{topic} message "), problems
    with pytest.raises(DamagedEpisodeError, match=rf"episode_000003\.mcap: damaged: {topic} message \d+: "):
        read_checked(path, 60, "complete")


@pytest.mark.parametrize("case", sorted(BAD_ENDS))
def test_a_malformed_end_record_is_damage(tmp_path: Path, case: str) -> None:
    raw = _session(tmp_path, end=BAD_ENDS[case])
    episode = read_episode(raw / "episode_000003.mcap", with_frames=False)
    assert episode.end is None and any("magvla.episode_end" in p for p in episode.problems())


def test_malformed_episode_metadata_makes_the_file_unreadable_not_a_traceback(tmp_path: Path) -> None:
    from magvla_data.record.writer import EPISODE_META_KEYS, EpisodeWriter

    meta = {k: None for k in EPISODE_META_KEYS} | {"format_version": 1, "episode_index": 0, "task": 7}
    w = EpisodeWriter(tmp_path / "ep.mcap", meta | {"software_version": "t", "start_host_ns": "0", "um_per_tick": 1})
    w.abandon()
    with pytest.raises(RawEpisodeError, match=r"ep\.mcap: not a valid magvla episode .*field 'task'"):
        read_episode(tmp_path / "ep.mcap")


@pytest.mark.slow
@pytest.mark.parametrize("case", ["lacks-field", "null-position", "frames-string"])
def test_every_reader_names_the_damaged_episode_without_a_traceback(tmp_path: Path, case: str, capsys) -> None:
    bad_end = BAD_ENDS.get(case)
    raw = _session(tmp_path, end=bad_end) if bad_end else _session(tmp_path, [BAD_MESSAGES[case]])
    name = "episode_000003.mcap"
    for argv, codes in (
        (["episodes", str(raw), "--json"], (0,)),
        (["label-phases", str(raw)], (0, 2)),
        (["inspect", str(raw), "--episode", "3", "--save", str(tmp_path / "x.rrd")], (0, 2)),
        (["report", str(raw), "--out", str(tmp_path / "QA")], (0,)),
        (["build-dataset", str(raw), "--out", str(tmp_path / "DS")], (0, 2)),
    ):
        code = main(argv)
        captured = capsys.readouterr()
        assert code in codes, (argv, code, captured.err)
        assert "Traceback" not in captured.err and "internal error" not in captured.err, (argv, captured.err)
        if argv[0] == "episodes":
            assert '"status": "damaged"' in captured.out.replace('"status":"damaged"', '"status": "damaged"')
        if code == 2:
            assert name in captured.err, (argv, captured.err)


def test_the_schemas_the_writer_declares_are_the_ones_checked() -> None:
    from magvla_data.record.validate import end_problem, message_problem
    from magvla_data.record.writer import JSON_SCHEMAS, TOPIC_SCHEMAS

    assert message_problem("/manipulator/left", GOOD_STATE) is None
    assert message_problem("/someone_elses/topic", {"anything": None}) is None  # not magvla's: taken as it is
    for topic, schema in TOPIC_SCHEMAS.items():  # every declared field is required
        for name in JSON_SCHEMAS[schema]:
            assert message_problem(topic, {}) is not None
            assert message_problem(topic, {name: object()}) is not None
    assert end_problem({"status": "complete", "frames": 3, "summary": None}) is None
    assert "frames" in (end_problem({"status": "complete", "frames": 2.5}) or "")
