from pathlib import Path

import numpy as np
import pytest

from magvla_data.record.reader import read_episode
from magvla_data.record.session import MANIFEST, Session, SessionError
from magvla_data.record.sim_recorder import SimRecordConfig, record_sim_session


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("raw") / "session"
    record_sim_session(out, SimRecordConfig(task="A", episodes=1, seed=0, max_duration_s=4.0, jpeg_quality=50))
    return out


def test_crash_at_any_byte_keeps_everything_before_the_last_sync(finished: Path, tmp_path: Path) -> None:
    """Cut the episode file at random byte offsets (a crash at that moment) and recover it."""
    source = (finished / "episode_000000.mcap").read_bytes()
    full = read_episode(finished / "episode_000000.mcap", with_frames=False)
    rng = np.random.default_rng(0)
    for cut in sorted(rng.integers(2000, len(source) - 100, size=6)):
        root = tmp_path / f"cut{cut}"
        root.mkdir()
        session = Session(root=root, backend="sim", created_wall="x")
        entry = session.begin("A", 0, 0)
        (root / entry.file).write_bytes(source[:cut])
        recovered = Session.open(root)  # opening recovers
        e = recovered.episodes[0]
        assert e.status == "recovered"
        episode = read_episode(root / e.file)
        assert episode.complete and episode.end is not None and episode.end["status"] == "recovered"
        # everything in a chunk that lies wholly before the cut survives: at most one 0.5 s chunk is lost
        cut_fraction = cut / len(source)
        expected_s = cut_fraction * 4.0
        kept_s = episode.last_log_ns / 1e9
        assert kept_s >= expected_s - 0.5 - 0.25, (cut, kept_s, expected_s)
        assert len(episode.frames) <= len(full.frames)
        if episode.frames:
            episode.frames[-1].decode()


def test_manifest_is_replaced_atomically(finished: Path) -> None:
    assert not list(finished.glob(".*tmp"))
    session = Session.open(finished)
    assert [e.status for e in session.episodes] == ["timeout"]  # 4 s: ended by --max-duration


def test_in_flight_entry_without_data_is_marked_aborted(tmp_path: Path) -> None:
    session = Session.open(tmp_path / "s")
    session.begin("B", 1, 0)  # killed before the file was created
    reopened = Session.open(tmp_path / "s")
    assert reopened.episodes[0].status == "aborted"
    assert "before anything was recorded" in (reopened.episodes[0].reason or "")


def test_refuses_a_foreign_folder(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(SessionError, match="no session.json"):
        Session.open(tmp_path)


def test_broken_manifest_is_reported_with_its_path(tmp_path: Path) -> None:
    (tmp_path / MANIFEST).write_text("{not json")
    with pytest.raises(SessionError, match="session.json: not a valid session manifest"):
        Session.open(tmp_path)


def test_reader_survives_a_cut_at_any_byte(finished: Path, tmp_path: Path) -> None:
    from magvla_data.record.reader import iter_records

    source = (finished / "episode_000000.mcap").read_bytes()
    counts = []
    for cut in np.linspace(10, len(source) - 1, 150).astype(int):
        path = tmp_path / "cut.mcap"
        path.write_bytes(source[:cut])
        counts.append(sum(1 for _ in iter_records(path)))  # never raises, whatever the cut
    assert counts == sorted(counts) and counts[-1] > counts[0]
