"""A session's manifest is derived data: ``magvla recover`` rebuilds a lost or damaged session.json from the episode
files themselves, keeping curation decisions and the bytes of everything it cannot use."""

import json
from pathlib import Path

import pytest

from cli.main import main
from magvla_data.record.session import MANIFEST, QUARANTINE, Session, SessionError
from magvla_data.record.sim_recorder import SimRecordConfig, record_sim_session

KEYS = ("index", "file", "task", "seed", "status", "reason", "frames", "operator", "start_host_ns", "end_host_ns")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rebuild") / "RAW"
    record_sim_session(out, SimRecordConfig(task="B", episodes=2, seed=5, max_duration_s=2.0, jpeg_quality=40))
    return out


def _copy(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for p in src.iterdir():
        if p.is_file():
            (dst / p.name).write_bytes(p.read_bytes())
    return dst


def _entries(raw: Path) -> list[dict]:
    data = json.loads((raw / MANIFEST).read_text())["episodes"]
    return [{k: e[k] for k in KEYS} | {"duration_s": round(e["duration_s"], 3)} for e in data]


@pytest.mark.parametrize("loss", ["deleted", "garbage", "cut-short", "wrong-shape"])
def test_a_lost_or_damaged_manifest_is_rebuilt_from_the_episode_files(
    recorded: Path, tmp_path: Path, loss: str, capsys
) -> None:
    raw = _copy(recorded, tmp_path / "RAW")
    before = _entries(raw)
    assert main(["episodes", "reject", str(raw), "--episode", "1", "--reason", "cargo slipped"]) == 0
    manifest = raw / MANIFEST
    original = manifest.read_bytes()
    {
        "deleted": lambda: manifest.unlink(),
        "garbage": lambda: manifest.write_bytes(b"\x00\xff not json"),
        "cut-short": lambda: manifest.write_bytes(original[: len(original) // 2]),
        "wrong-shape": lambda: manifest.write_text('{"episodes": 3}'),
    }[loss]()
    damaged = manifest.read_bytes() if manifest.exists() else None
    assert main(["episodes", str(raw)]) == 2
    assert "magvla recover" in capsys.readouterr().err  # every other command says how to mend it
    assert main(["recover", str(raw)]) == 0
    out = capsys.readouterr().out
    assert "rebuilt session.json from 2 episode file(s)" in out
    assert _entries(raw) == before
    if damaged is not None:  # the damaged manifest's bytes are kept
        assert (raw / QUARANTINE / MANIFEST).read_bytes() == damaged
    assert main(["episodes", str(raw), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["episodes"]
    assert [r["status"] for r in rows] == ["timeout", "rejected"] and rows[1]["reject_reason"] == "cargo slipped"


def test_an_unfinished_and_an_unreadable_episode_are_recovered_and_quarantined(recorded: Path, tmp_path: Path) -> None:
    raw = _copy(recorded, tmp_path / "RAW")
    whole = (raw / "episode_000001.mcap").read_bytes()
    (raw / "episode_000001.mcap").write_bytes(whole[: len(whole) * 2 // 3])  # the recorder was killed
    (raw / "episode_000002.mcap").write_bytes(b"junk that is no MCAP file")
    (raw / MANIFEST).unlink()
    assert main(["recover", str(raw)]) == 0
    session = Session.open(raw, create=False)
    assert [(e.index, e.status) for e in session.episodes] == [(0, "timeout"), (1, "recovered")]
    assert (raw / QUARANTINE / "episode_000002.mcap").read_bytes() == b"junk that is no MCAP file"
    assert (raw / QUARANTINE / "episode_000001.mcap").read_bytes() == whole[: len(whole) * 2 // 3]
    assert session.episodes[1].frames > 0


def test_a_folder_without_episode_files_is_not_made_a_session(tmp_path: Path, capsys) -> None:
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("x")
    assert main(["recover", str(tmp_path / "notes")]) == 2
    assert "has no session.json" in capsys.readouterr().err
    assert not (tmp_path / "notes" / MANIFEST).exists()
    with pytest.raises(SessionError, match="has no session.json"):
        Session.open(tmp_path / "notes", create=False)
