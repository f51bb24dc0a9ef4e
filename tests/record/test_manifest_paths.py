"""A session's manifest from anywhere: every path stays inside the session, every field is checked, and nothing
outside is read, moved or written (session.py, paths.py)."""

import json
import os
from pathlib import Path

import pytest

from cli.main import main
from magvla_data.errors import BadInput
from magvla_data.paths import OutsideFolderError, inside
from magvla_data.record.session import MANIFEST, QUARANTINE, Session, SessionError
from tests.synthetic import regular, write_episode


@pytest.fixture
def session(tmp_path: Path) -> Path:
    raw = Session.open(tmp_path / "RAW")
    write_episode(raw, "A", regular(1.0))
    write_episode(raw, "B", regular(1.0))
    return tmp_path / "RAW"


def _edit(raw: Path, k: int, **changes: object) -> None:
    data = json.loads((raw / MANIFEST).read_text())
    data["episodes"][k].update(changes)
    (raw / MANIFEST).write_text(json.dumps(data))


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize(
    "file",
    ["../outside/ep.mcap", "/ABS/outside/ep.mcap", "sub/../../outside/ep.mcap", "..", "", "a\\..\\b.mcap"],
    ids=["dotdot", "absolute", "nested-dotdot", "bare-dotdot", "empty", "backslash"],
)
@pytest.mark.parametrize("status", ["complete", "recording"])
def test_an_episode_file_outside_the_session_is_refused_and_never_touched(
    session: Path, tmp_path: Path, file: str, status: str, capsys
) -> None:
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "ep.mcap").write_bytes((session / "episode_000000.mcap").read_bytes())
    _edit(session, 0, file=file.replace("/ABS", str(tmp_path)), status=status)
    before = _snapshot(outside)
    with pytest.raises(BadInput, match=r"session\.json: episode 0: file"):
        Session.open(session, create=False)
    for argv in (
        ["episodes", str(session), "--json"],
        ["label-phases", str(session)],
        ["build-dataset", str(session), "--out", str(tmp_path / "DS")],
        ["recover", str(session)],
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "session.json: episode 0: file" in err[0], (argv, err)
    assert _snapshot(outside) == before and not (session / QUARANTINE).exists() and not (tmp_path / "DS").exists()


def test_a_symlink_that_leads_outside_is_refused(session: Path, tmp_path: Path, capsys) -> None:
    outside = tmp_path / "outside"
    outside.mkdir()
    real = session / "episode_000000.mcap"
    os.replace(real, outside / "ep.mcap")
    real.symlink_to(outside / "ep.mcap")
    _edit(session, 0, status="recording")
    before = _snapshot(outside)
    for argv in (["episodes", str(session)], ["label-phases", str(session)], ["recover", str(session)]):
        assert main(argv) == 2
        assert "is a link to" in capsys.readouterr().err
    assert _snapshot(outside) == before and real.is_symlink() and not (session / QUARANTINE).exists()


def test_quarantine_keeps_the_bytes_of_a_symlinked_episode_not_the_link(session: Path) -> None:
    """An in-flight episode whose name is a link (to a file inside the session) that cannot be read: the bytes
    themselves go to quarantine/, so nothing depends on the link's target staying there."""
    inner = session / "elsewhere.bin"
    inner.write_bytes(b"not an mcap file at all")
    link = session / "episode_000001.mcap"
    link.unlink()
    link.symlink_to(inner.name)
    _edit(session, 1, status="recording")
    opened = Session.open(session)
    entry = opened.episodes[1]
    assert entry.status == "aborted" and entry.quarantined is not None
    kept = session / entry.quarantined
    assert not kept.is_symlink() and kept.read_bytes() == b"not an mcap file at all"
    assert not link.exists() and not link.is_symlink()


@pytest.mark.parametrize(
    ("changes", "says"),
    [
        ({"frames": "90"}, "field 'frames' must be an integer >= 0, got '90'"),
        ({"frames": -1}, "field 'frames' must be an integer >= 0"),
        ({"frames": True}, "field 'frames' must be an integer"),
        ({"index": 1}, "two episodes have index 1"),
        ({"index": -3}, "field 'index' must be an integer >= 0"),
        ({"file": "episode_000001.mcap"}, "two episodes have file 'episode_000001.mcap'"),
        ({"file": "notes.txt"}, "must name an .mcap file"),
        ({"file": ".hidden.mcap"}, "is not a plain file name"),
        ({"task": "D"}, "field 'task' must be one of A, B, C, got 'D'"),
        ({"status": "done"}, "field 'status' must be one of"),
        ({"duration_s": float("nan")}, "field 'duration_s' must be a number of seconds >= 0"),
        ({"duration_s": "5"}, "field 'duration_s' must be a number"),
        ({"seed": 1.5}, "field 'seed' must be int or null"),
        ({"summary": [1]}, "field 'summary' must be dict or null"),
        ({"quarantined": "../x"}, "episode 0: quarantined: '../x' leads outside"),
        ({"shape": [1]}, "unknown field 'shape'"),
        ({"start_host_ns": None}, "field 'start_host_ns' must be an integer"),
    ],
)
def test_every_manifest_field_is_checked(session: Path, changes: dict, says: str, capsys) -> None:
    _edit(session, 0, **changes)
    with pytest.raises(BadInput, match="session.json") as info:
        Session.open(session, create=False)
    assert says in str(info.value) and "\n" not in str(info.value)
    assert main(["episodes", str(session), "--quick"]) == 2
    assert says in capsys.readouterr().err


@pytest.mark.parametrize(
    "manifest",
    ['{"episodes": {}}', "[]", '{"episodes": [], "backend": 3, "created_wall": "x"}', '{"episodes": [7]}'],
)
def test_a_manifest_of_the_wrong_shape_is_named(session: Path, manifest: str) -> None:
    (session / MANIFEST).write_text(manifest)
    with pytest.raises(SessionError, match=r"session\.json: "):
        Session.open(session, create=False)


def test_inside_follows_links_and_refuses_escapes(tmp_path: Path) -> None:
    (tmp_path / "root" / "sub").mkdir(parents=True)
    root = tmp_path / "root"
    assert inside(root, "sub/file.mp4", "x") == root / "sub" / "file.mp4"
    (root / "up").symlink_to("..")
    (root / "ok").symlink_to("sub")
    assert inside(root, "ok/file.mp4", "x") == root / "ok" / "file.mp4"
    for bad in ("up/x", "../x", "/etc/passwd", 5, None, "a\0b"):
        with pytest.raises(OutsideFolderError, match="^info.json: video_path: "):
            inside(root, bad, "info.json: video_path")
