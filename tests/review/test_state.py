"""The review page's data side (magvla_data/review/state.py, timeline.py): rows with magvla episodes' columns and
flags, flagged first; decisions through the CLI's code, seen both ways; damaged and in-flight episodes."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from magvla_data.episodes import COLUMNS, episode_rows, flags
from magvla_data.errors import BadInput
from magvla_data.labels import override_path, sidecar_path
from magvla_data.record.reader import read_episode, read_first_frame
from magvla_data.record.session import Session
from magvla_data.review.state import ReviewError, ReviewState
from magvla_data.review.timeline import tick_to_px, timeline
from tests.synthetic import regular, synthetic_session, write_episode

ROOT = Path(__file__).resolve().parents[2]
runner = CliRunner()


def _cli_rows(raw: Path) -> dict[int, dict]:
    result = runner.invoke(app, ["episodes", str(raw), "--json"])
    assert result.exit_code == 0, result.output
    return {r["index"]: r for r in json.loads(result.stdout)["episodes"]}


def test_rows_are_magvla_episodes_rows_with_their_flags_the_flagged_first(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW")
    sidecar_path(raw / "episode_000002.mcap").unlink()  # no labels: a flag
    state = ReviewState([raw], check_in_background=False)
    before = state.rows()
    assert before["checked"] == 0 and before["to_check"] == 4
    assert state.check_all() == 4 and state.check_all() == 0  # each file checked once
    listed = state.rows()
    assert listed["checked"] == 4
    assert [r["index"] for r in listed["episodes"]] == [2, 0, 1, 3]
    assert listed["episodes"][0]["flags"] == ["labels: none"]
    cli = episode_rows([raw])
    for row in listed["episodes"]:
        twin = next(r for r in cli if r["index"] == row["index"])
        assert {c: row[c] for c in COLUMNS} == {c: twin[c] for c in COLUMNS}
        assert row["flags"] == flags(twin) and row["session_id"] == 0


def test_a_decision_on_the_page_is_the_clis_and_the_clis_show_on_the_page(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW")
    state = ReviewState([raw], check_in_background=False)
    version = state.version()
    row = state.decide(0, 1, {"action": "reject", "reason": "robot stuck on the wall"})
    assert row["status"] == "rejected" and row["flags"] == ["rejected: robot stuck on the wall"]
    assert _cli_rows(raw)[1]["reject_reason"] == "robot stuck on the wall"
    assert state.version() != version
    row = state.decide(0, 2, {"action": "trim", "start_s": 0.5, "end_s": 2.5})
    assert row["trim"] == [0.5, 2.5] and _cli_rows(raw)[2]["trim"] == [0.5, 2.5]
    assert state.decide(0, 2, {"action": "trim", "start_s": 0, "end_s": None})["trim"] is None  # keep all
    version = state.version()
    result = runner.invoke(app, ["episodes", "accept", str(raw), "--episode", "1"])  # the CLI, then the page
    assert result.exit_code == 0, result.output
    assert state.version() != version
    assert state.row(0, 1)["status"] == "complete" and state.row(0, 1)["flags"] == []


@pytest.mark.parametrize(
    ("request_", "match"),
    [
        ({"action": "reject"}, "a rejection needs --reason"),
        ({"action": "accept"}, "is not rejected; nothing to accept"),
        ({"action": "trim", "start_s": 1.0, "end_s": 1.5}, "keep at least 1.0 s"),
        ({"action": "trim", "start_s": "1", "end_s": 2}, "must be numbers of seconds"),
        ({"action": "trim", "start_s": 2.5, "end_s": 1.0}, "is not a span inside the episode"),
        ({"action": "switch", "at_s": "soon"}, "must be a number of seconds"),
        ({"action": "delete"}, "unknown decision 'delete'"),
    ],
)
def test_a_bad_decision_is_one_line_and_writes_nothing(tmp_path: Path, request_: dict, match: str) -> None:
    raw = synthetic_session(tmp_path / "RAW", "A")
    state = ReviewState([raw], check_in_background=False)
    with pytest.raises(BadInput, match=match) as caught:
        state.decide(0, 0, request_)
    assert "\n" not in str(caught.value)
    assert not (raw / "curation.json").exists()


def test_the_page_names_sessions_and_episodes_by_number_only(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW", "A")
    state = ReviewState([raw], check_in_background=False)
    for args in ((1, 0), (-1, 0), (0, 5)):
        with pytest.raises(ReviewError):
            state.row(*args)
    with pytest.raises(ReviewError, match="no frame 999"):
        state.frame(0, 0, 999)
    with pytest.raises(BadInput, match="no recording session here"):
        ReviewState([tmp_path / "empty"], check_in_background=False)


def test_a_damaged_episode_is_shown_with_what_is_wrong(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW", "AB")
    path = raw / "episode_000001.mcap"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte in a chunk
    path.write_bytes(bytes(data))
    state = ReviewState([raw], check_in_background=False)
    state.check_all()
    rows = state.rows()["episodes"]
    assert rows[0]["index"] == 1 and rows[0]["status"] == "damaged"
    assert rows[0]["flags"][0].startswith("damaged: chunk fails its CRC")
    view = state.timeline(0, 1)
    assert view["problems"] and view["problems"][0].startswith("chunk fails its CRC")
    (raw / "episode_000000.mcap").unlink()
    assert state.rows()["episodes"][0]["flags"][0].startswith("damaged: missing")
    with pytest.raises(ReviewError, match="missing"):
        state.timeline(0, 0)


def test_the_timeline_of_a_simulated_episode(docs_raw: Path, tmp_path: Path) -> None:
    raw = tmp_path / "RAW"
    shutil.copytree(docs_raw, raw)
    state = ReviewState([raw], check_in_background=False)
    view = state.timeline(0, 0)
    episode = read_episode(raw / "episode_000000.mcap")
    assert view["frames"] == len(episode.frames) == len(view["frame_s"])
    assert view["paths_in_pixels"] and set(view["paths"]) == {"left", "right"}
    first = episode.topics["/manipulator/left"][0]["position_ticks"][:2]
    to_px = tick_to_px(episode.meta)
    assert to_px is not None  # the simulator's mounts: where a tick lands in the image
    assert view["paths"]["left"]["xy"][0] == pytest.approx(to_px(0, np.array(first)).tolist(), abs=1e-3)
    assert view["ground_truth"][0][1] == 0 and view["labels"]["changes"][0][1] == 0
    assert view["labels"]["confidence"] == json.loads(sidecar_path(episode.path).read_text())["confidence"]
    assert set(view["speed"]) == {"left", "right"} and not view["read_only"]
    assert state.frame(0, 0, 0) == episode.frames[0].jpeg == read_first_frame(episode.path).jpeg  # type: ignore[union-attr]
    assert state.frame(0, 0, 5) == episode.frames[5].jpeg


def test_a_session_without_a_tick_calibration_draws_its_paths_in_ticks(tmp_path: Path) -> None:
    """As a lab rig's session: no simulator (no phases of its own), no mount origins in the rig config."""
    raw = synthetic_session(tmp_path / "RAW", "A")
    view = ReviewState([raw], check_in_background=False).timeline(0, 0)
    assert not view["paths_in_pixels"] and view["ground_truth"] is None
    assert view["paths"]["left"]["xy"][0] == [1000.0, 2000.0]  # the arm's first report, in ticks
    assert view["labels"]["changes"] == [[0.0, 0], [1.5, 1]]


def test_stalls_and_dropped_frames_are_marked_on_the_timeline(tmp_path: Path) -> None:
    raw = tmp_path / "RAW"
    session = Session.open(raw)
    frame_s = np.delete(regular(4.0), np.arange(30, 36))  # 6 frames missing at 1 s ...
    stall = {"host_ns": 2_600_000_000, "kind": "camera_stall", "detail": {"duration_s": 0.6, "from_s": 2.0}}
    path = write_episode(session, "A", frame_s, extra_messages=[("/events", stall)])
    episode = read_episode(path)
    object.__setattr__(episode.frames[30], "seq", episode.frames[30].seq + 6)  # ... with their sequence numbers
    marks = timeline(episode, {"trim": None, "duration_s": 4.2})["marks"]
    assert marks == [
        {"kind": "dropped_frames", "t_s": 1.2, "count": 6},
        {"kind": "camera_stall", "t_s": 2.0, "duration_s": 0.6},
    ]


def test_moving_the_switch_writes_an_override_and_labels_again(docs_raw: Path, tmp_path: Path) -> None:
    raw = tmp_path / "RAW"
    shutil.copytree(docs_raw, raw)
    path = raw / "episode_000000.mcap"
    recording = path.read_bytes()
    state = ReviewState([raw], check_in_background=False)
    row = state.decide(0, 0, {"action": "switch", "at_s": 1.5})
    labels = json.loads(sidecar_path(path).read_text())
    assert labels["source"] == "auto+override" and row["switch_time_s"] == labels["switch_time_s"]
    assert 1.5 <= labels["switch_time_s"] < 1.5 + 0.04  # the first frame at or after it
    assert state.timeline(0, 0)["override_switch_s"] == labels["switch_time_s"]
    result = runner.invoke(app, ["episodes", "switch", str(raw), "--episode", "0", "--auto", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["source"] == "auto" and not override_path(path).exists()
    assert path.read_bytes() == recording
    result = runner.invoke(app, ["episodes", "switch", str(raw), "--episode", "0", "--at", "99"])
    assert result.exit_code == 2 and "is not inside the episode" in result.output
    result = runner.invoke(app, ["episodes", "switch", str(raw), "--episode", "0"])
    assert result.exit_code == 2 and "give --at SECONDS or --auto" in result.output


@pytest.mark.slow
def test_a_session_being_recorded_is_reviewed_and_its_episode_in_flight_is_read_only(tmp_path: Path) -> None:
    raw = tmp_path / "RAW"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    child = subprocess.Popen(
        [sys.executable, str(ROOT / "tests" / "record" / "_live_child.py"), str(raw)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert child.stdout is not None
        for line in child.stdout:  # episode 0 finished, episode 1 a second in
            k, t_s = line.split()
            if k == "1" and float(t_s) > 1.0:
                break
        finished = (raw / "episode_000000.mcap").read_bytes()
        state = ReviewState([raw], check_in_background=False)
        rows = {r["index"]: r for r in state.rows()["episodes"]}
        assert rows[1]["recorded_status"] == "recording" and rows[1]["flags"][0].startswith("recording: being")
        view = state.timeline(0, 1)
        assert view["read_only"] and view["frames"] > 10 and view["problems"] == []
        assert state.frame(0, 1, 0)[:2] == b"\xff\xd8"
        for request_ in ({"action": "reject", "reason": "x"}, {"action": "switch", "at_s": 0.5}):
            with pytest.raises(ReviewError, match="still being recorded"):
                state.decide(0, 1, request_)
        assert state.decide(0, 0, {"action": "reject", "reason": "practice run"})["status"] == "rejected"
        assert (raw / "episode_000000.mcap").read_bytes() == finished
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)


def test_the_rows_are_read_again_only_when_a_session_changed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each page request builds rows; the manifests and side files are read again only when one of them changed or
    a session's lock holder did (a recorder that started, ended or died), and a change shows at once."""
    import magvla_data.review.state as state_module
    from magvla_data.record.lock import SessionLock

    raw = synthetic_session(tmp_path / "RAW")
    reads: list[int] = []
    real = state_module.manifest_rows
    monkeypatch.setattr(state_module, "manifest_rows", lambda roots: reads.append(1) or real(roots))
    state = ReviewState([raw], check_in_background=False)
    for _ in range(3):
        state.rows()
        state.row(0, 1)["status"] = "changed by a caller"  # a copy: the next request does not see it
    assert len(reads) == 1 and state.row(0, 1)["status"] == "complete"
    runner.invoke(app, ["episodes", "reject", str(raw), "--episode", "1", "--reason", "cargo lost"])  # the CLI
    assert state.row(0, 1)["status"] == "rejected" and len(reads) == 2
    lock = SessionLock.acquire(raw, "magvla record")  # a recorder starts: the same files, another holder
    state.rows()
    assert len(reads) == 3
    lock.release()
    state.rows()
    state.rows()
    assert len(reads) == 4
