"""Curation through the CLI: magvla episodes (list / reject / accept / trim), honoured by label-phases and
build-dataset; duplicates refused at record and at build; recordings never change; rebuilds are byte-identical."""

from __future__ import annotations

import hashlib
import json
import shutil
import threading
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from magvla_data.record.curation import CURATION, Curation, decide
from magvla_data.record.session import Session
from tests.synthetic import FAST_VIDEO_ARGS, synthetic_session

runner = CliRunner()


def _digests(root: Path) -> dict[str, str]:
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.iterdir())
        if p.suffix == ".mcap" or p.name == "session.json"
    }


def _rows(*raw: Path) -> list[dict]:
    result = runner.invoke(app, ["episodes", *map(str, raw), "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)["episodes"]


def _build(raw: list[Path], out: Path, *extra: str) -> dict:
    args = ["build-dataset", *map(str, raw), "--out", str(out), "--json", *FAST_VIDEO_ARGS, *extra]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_list_shows_every_column_and_the_plain_table(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW")
    rows = _rows(raw)
    assert [r["index"] for r in rows] == [0, 1, 2, 3] and [r["task"] for r in rows] == list("ABCA")
    for key in (
        "operator",
        "seed",
        "status",
        "frames",
        "duration_s",
        "dropped_frames",
        "camera_stalls",
        "label_confidence",
        "switch_time_s",
        "trim",
        "reject_reason",
        "intervention",
        "duplicate_of",
    ):
        assert key in rows[0], key
    assert {r["status"] for r in rows} == {"complete"} and all(r["checked"] for r in rows)
    assert rows[0]["frames"] == 90 and rows[0]["label_confidence"] == 1.0 and rows[0]["dropped_frames"] == 0
    assert rows[0]["duplicate_of"] is None and rows[0]["intervention"] is False
    table = runner.invoke(app, ["episodes", str(raw)])  # `episodes RAW` is `episodes list RAW`
    assert table.exit_code == 0 and "complete" in table.stdout and "duplicate of" in table.stdout


def test_reject_accept_trim_are_logged_beside_the_recordings_which_never_change(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW")
    before = _digests(raw)
    result = runner.invoke(app, ["episodes", "reject", str(raw), "--episode", "1", "--reason", "cargo stuck"])
    assert result.exit_code == 0 and "rejected (cargo stuck)" in result.stdout
    assert (
        runner.invoke(app, ["episodes", "trim", str(raw), "--episode", "2", "--start", "0.5", "--end", "2.5"]).exit_code
        == 0
    )
    rows = _rows(raw)
    assert rows[1]["status"] == "rejected" and rows[1]["reject_reason"] == "cargo stuck"
    assert rows[1]["recorded_status"] == "complete" and rows[1]["decided_at"]
    assert rows[2]["trim"] == [0.5, 2.5] and rows[2]["labels"].startswith("stale")
    assert runner.invoke(app, ["episodes", "accept", str(raw), "--episode", "1"]).exit_code == 0
    assert _rows(raw)[1]["status"] == "complete"
    log = json.loads((raw / CURATION).read_text())["decisions"]
    assert [(d["episode"], d["action"]) for d in log] == [(1, "reject"), (2, "trim"), (1, "accept")]
    assert all(d["at"] for d in log)  # when each was made
    assert _digests(raw) == before  # recordings and the recorder's manifest untouched


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["reject", "--episode", "9", "--reason", "x"], "episode 9: no such episode (the session has episodes 0-3)"),
        (["reject", "--episode", "0", "--reason", " "], "needs --reason"),
        (["trim", "--episode", "0", "--start", "2", "--end", "1"], "is not a span inside the episode"),
        (["trim", "--episode", "0", "--start", "0", "--end", "0.5"], "keep at least 1.0 s"),
        (["trim", "--episode", "0", "--start", "nan"], "finite"),
        (["accept", "--episode", "0"], "is not rejected"),
    ],
)
def test_bad_decisions_are_one_line_and_write_nothing(tmp_path: Path, args: list[str], message: str) -> None:
    raw = synthetic_session(tmp_path / "RAW", "A")
    # a session of one episode: the list of episodes in the message is "0"
    message = message.replace("episodes 0-3", "episodes 0")
    result = runner.invoke(app, ["episodes", args[0], str(raw), *args[1:]])
    assert result.exit_code == 2, result.output
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (raw / CURATION).exists()


def test_a_damaged_curation_file_is_named(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW", "ABC")
    (raw / CURATION).write_text('{"decisions": [{"episode": 0, "action": "delete", "at": "now"}]}')
    for cmd in (["episodes", str(raw)], ["build-dataset", str(raw), "--out", str(tmp_path / "DS")]):
        result = runner.invoke(app, cmd)
        assert result.exit_code == 2 and f"{raw / CURATION}: unknown action 'delete'" in result.stderr, cmd


def test_decisions_from_many_curators_at_once_are_all_kept(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW", "AB")
    durations = {0: 3.0, 1: 3.0}
    threads = [
        threading.Thread(target=decide, args=(raw, i % 2, "reject"), kwargs={"episodes": durations, "reason": str(i)})
        for i in range(16)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(int(d.reason) for d in Curation.load(raw).decisions) == list(range(16))


def test_build_and_labels_honour_the_decisions_and_the_card_says_why(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW", "ABCAB")
    runner.invoke(app, ["episodes", "reject", str(raw), "--episode", "1", "--reason", "operator slipped"])
    runner.invoke(app, ["episodes", "trim", str(raw), "--episode", "2", "--start", "1", "--end", "2.5"])
    stale = runner.invoke(app, ["build-dataset", str(raw), "--out", str(tmp_path / "DS")])
    assert stale.exit_code == 2 and "labelled under another trim" in stale.stderr
    labelled = runner.invoke(app, ["label-phases", str(raw), "--json"])
    assert labelled.exit_code == 0, labelled.output
    summary = json.loads(labelled.stdout)
    assert summary["skipped"] == [{"episode": "RAW/episode_000001", "reason": "rejected: operator slipped"}]
    frames = {e["episode"]: e["frames"] for e in summary["episodes"]}
    assert frames["RAW/episode_000002"] == 46  # 1.0 .. 2.5 s at 30 Hz, both ends kept
    sidecar = json.loads((raw / "episode_000002.labels.json").read_text())
    assert sidecar["span"] == {"start_s": 1.0, "end_s": 2.5, "first_frame": 30}
    built = _build([raw], tmp_path / "DS", "--exclude", "RAW:4")
    out = {d["episode"]: d["reason"] for d in built["left_out"]}
    assert out["RAW/episode_000001"].startswith("rejected: operator slipped")
    assert out["RAW/episode_000004"] == "excluded (--exclude)"
    split = json.loads((tmp_path / "DS" / "split.json").read_text())["episodes"]
    assert set(split) == {"RAW/episode_000000", "RAW/episode_000002", "RAW/episode_000003"}
    assert split["RAW/episode_000002"]["trim"] == [1.0, 2.5] and split["RAW/episode_000002"]["frames"] == 20
    assert split["RAW/episode_000002"]["history_rows"] == 5  # 0.5 s before the trim, history for its first samples
    card = (tmp_path / "DS" / "README.md").read_text()
    assert "RAW/episode_000001: rejected: operator slipped" in card and "kept 1-2.5 s" in card
    from magvla_data.dataset.build import load_split

    entry = split["RAW/episode_000002"]
    ds = load_split(tmp_path / "DS", entry["split"])
    rows = [ds.hf_dataset[i] for i in range(len(ds.hf_dataset))]
    mine = [r for r in rows if int(r["episode_index"]) == entry["episode_index"]]
    times = [float(r["capture_time_s"].reshape(-1)[0]) for r in mine if int(r["history_only"].reshape(-1)[0]) == 0]
    assert len(times) == 15 and times[0] == pytest.approx(1.0) and times[-1] == pytest.approx(2.4)
    # the kept span, on the recording's own time base; before it, the half second of history
    before = [float(r["capture_time_s"].reshape(-1)[0]) for r in mine if int(r["history_only"].reshape(-1)[0]) == 1]
    assert before == pytest.approx([0.5, 0.6, 0.7, 0.8, 0.9])


def test_selection_specs(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW", "ABCAB")
    built = _build([raw], tmp_path / "DS", "--episodes", "RAW:0-2,4")
    assert built["left_out"] == [{"episode": "RAW/episode_000003", "reason": "not selected (--episodes)"}]
    for spec, message in (
        ("RAW:9", "has no episode 9"),
        ("OTHER:1", "'OTHER' matches none of the sessions given"),
        ("RAW:3-1", "is not an increasing range"),
        ("RAW:x", "'x' is not an episode index or range"),
        ("0-3", "expected SESSION:EPISODES"),
    ):
        result = runner.invoke(app, ["build-dataset", str(raw), "--out", str(tmp_path / "X"), "--episodes", spec])
        assert result.exit_code == 2 and message in result.stderr, (spec, result.stderr)
        assert not (tmp_path / "X").exists()


def test_identical_recordings_are_refused_dropped_or_kept_together(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW", "ABCA")
    copy = tmp_path / "COPY"
    shutil.copytree(raw, copy)  # the same recordings under another session name
    rows = _rows(raw, copy)
    assert rows[4]["duplicate_of"] == "RAW/episode_000000" and rows[0]["duplicate_of"] is None
    result = runner.invoke(app, ["build-dataset", str(raw), str(copy), "--out", str(tmp_path / "DS")])
    assert result.exit_code == 2
    assert "COPY/episode_000000: the same recording as RAW/episode_000000" in result.stderr
    dropped = _build([raw, copy], tmp_path / "DS", "--duplicates", "drop")
    assert sum(dropped["episodes"].values()) == 4 and len(dropped["left_out"]) == 4
    _build([raw, copy], tmp_path / "DS2", "--duplicates", "keep")
    split = json.loads((tmp_path / "DS2" / "split.json").read_text())["episodes"]
    for k in range(4):
        assert split[f"RAW/episode_00000{k}"]["split"] == split[f"COPY/episode_00000{k}"]["split"]


def test_a_damaged_episode_is_listed_as_damaged(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW", "AB")
    path = raw / "episode_000001.mcap"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    rows = _rows(raw)
    assert rows[1]["status"] == "damaged" and rows[1]["problems"] and rows[0]["status"] == "complete"
    (raw / "episode_000000.mcap").unlink()
    quick = json.loads(runner.invoke(app, ["episodes", str(raw), "--quick", "--json"]).stdout)["episodes"]
    assert quick[0]["status"] == "damaged" and "missing" in quick[0]["problems"][0]


def test_every_decision_survives_a_rebuild_byte_identically(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW", "ABCAB")
    runner.invoke(app, ["episodes", "reject", str(raw), "--episode", "4", "--reason", "blurred"])
    runner.invoke(app, ["episodes", "trim", str(raw), "--episode", "0", "--start", "0.5"])
    assert runner.invoke(app, ["label-phases", str(raw)]).exit_code == 0
    _build([raw], tmp_path / "A")
    _build([raw], tmp_path / "B")

    def files(root: Path) -> dict[str, bytes]:
        return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    a, b = files(tmp_path / "A"), files(tmp_path / "B")
    assert a.keys() == b.keys()
    differ = [k for k in a if a[k] != b[k]]
    assert differ == [], differ


def test_record_refuses_to_repeat_a_kept_simulated_episode(tmp_path: Path) -> None:
    raw = tmp_path / "RAW"
    cmd = ["record", "--backend", "sim", "--task", "A", "--seed", "3", "--max-duration", "1.5", "--out", str(raw)]
    assert runner.invoke(app, cmd).exit_code == 0
    again = runner.invoke(app, cmd)
    assert again.exit_code == 2 and len(Session.open(raw).episodes) == 1
    assert "task A, seed 3, operator scripted:" in again.stderr and "would repeat episode 0" in again.stderr
    assert "--seed 4" in again.stderr
    assert runner.invoke(app, ["episodes", "reject", str(raw), "--episode", "0", "--reason", "redo"]).exit_code == 0
    assert runner.invoke(app, cmd).exit_code == 0  # a rejected episode may be recorded again
    assert runner.invoke(app, [*cmd, "--allow-duplicates"]).exit_code == 0
    assert len(Session.open(raw).episodes) == 3


def test_no_decision_is_made_on_an_episode_still_being_recorded(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW", "A")
    recorder = Session.open(raw, owner="magvla record")  # holds the session, as a recorder does
    try:
        recorder.begin("A", 1, 0)  # episode 1, in flight
        for argv in (["reject", "--reason", "x"], ["trim", "--start", "0"], ["accept"], ["switch", "--at", "1"]):
            result = runner.invoke(app, ["episodes", argv[0], str(raw), "--episode", "1", *argv[1:]])
            assert result.exit_code == 2 and "still being recorded" in result.output, (argv, result.output)
        assert not (raw / CURATION).exists()
    finally:
        recorder.close()
