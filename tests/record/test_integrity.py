"""Nothing damaged passes silently: CRC-checked reads, frame counts against the manifest, recovery deletes nothing."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from magvla_data.record.reader import read_episode
from magvla_data.record.session import QUARANTINE, Session
from magvla_data.record.sim_recorder import SimRecordConfig, record_sim_session
from tests.synthetic import FAST_VIDEO_ARGS, regular, write_episode

runner = CliRunner()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("integrity") / "RAW"
    record_sim_session(out, SimRecordConfig(task="B", episodes=1, seed=3, max_duration_s=3.0, jpeg_quality=50))
    return out


def _copy(recorded: Path, tmp_path: Path) -> tuple[Path, Path]:
    raw = tmp_path / "RAW"
    shutil.copytree(recorded, raw)
    (raw / ".magvla.lock").unlink(missing_ok=True)
    return raw, raw / "episode_000000.mcap"


def _flip(path: Path, at: float, n_bytes: int = 1) -> None:
    data = bytearray(path.read_bytes())
    i = int(len(data) * at)
    for k in range(n_bytes):
        data[i + k] ^= 0x10 if n_bytes > 1 else 0x01
    path.write_bytes(bytes(data))


def test_an_intact_episode_has_no_problems(recorded: Path) -> None:
    session = Session.open(recorded)
    episode = read_episode(recorded / "episode_000000.mcap")
    assert episode.problems(session.episodes[0].frames) == [] and episode.bad_frames == 0


def _framed_chunk_body(path: Path) -> tuple[int, int]:
    """(offset, length) of the compressed records of a chunk (MCAP opcode 0x06) in the file's middle that holds
    frames: the largest of the middle half. Chunks close on wall time too (every 0.5 s), so on a loaded machine a
    chunk can hold a single arm report; the frames (JPEG) make a chunk that holds them the largest by far."""
    import struct

    data, offset, chunks = path.read_bytes(), 8, []
    while offset + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, offset)
        if opcode == 0x06:
            chunks.append((offset, length))
        offset += 9 + length
    middle = chunks[len(chunks) // 4 : max(len(chunks) // 4 + 1, 3 * len(chunks) // 4)]
    start, length = max(middle, key=lambda chunk: chunk[1])
    return start + 9, length


def test_the_chunk_reader_gives_what_mcaps_own_gives(recorded: Path) -> None:
    """``chunk_records`` frames the records as mcap's ``breakup_chunk`` does, for every chunk of a real episode."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader, breakup_chunk

    from magvla_data.record.reader import chunk_records

    with open(next(recorded.glob("episode_*.mcap")), "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) > 3
    for chunk in chunks:
        assert chunk_records(chunk) == breakup_chunk(chunk, validate_crc=True)


@pytest.mark.parametrize("n_bytes", [1, 64])
def test_flipped_bytes_mid_file_fail_the_chunk_crc(recorded: Path, tmp_path: Path, n_bytes: int) -> None:
    raw, path = _copy(recorded, tmp_path)
    body, length = _framed_chunk_body(path)  # inside a chunk (a flip between chunks is the data CRC's, below)
    data = bytearray(path.read_bytes())
    for k in range(n_bytes):
        data[body + length // 2 + k] ^= 0x10 if n_bytes > 1 else 0x01
    path.write_bytes(bytes(data))
    frames = Session.open(raw).episodes[0].frames
    episode = read_episode(path)
    problems = episode.problems(frames)
    assert any("chunk" in p and "at byte" in p and "s lost)" in p for p in problems), problems
    assert len(episode.frames) < frames  # the damaged chunk's frames are left out, never passed on


def test_a_flip_between_chunks_fails_the_data_section_crc(recorded: Path, tmp_path: Path) -> None:
    raw, path = _copy(recorded, tmp_path)
    body, length = _framed_chunk_body(path)
    data = bytearray(path.read_bytes())
    data[body + length + 12] ^= 0x01  # in the message index that follows the chunk
    path.write_bytes(bytes(data))
    problems = read_episode(path).problems(Session.open(raw).episodes[0].frames)
    assert problems, "a flip outside the chunks passed unnoticed"


def test_damage_outside_the_chunks_fails_the_data_section_crc(recorded: Path, tmp_path: Path) -> None:
    raw, path = _copy(recorded, tmp_path)
    data = bytearray(path.read_bytes())
    i = data.index(b"position_unit")  # a key of the episode metadata (outside every chunk)
    data[i : i + 4] = b"POSI"
    path.write_bytes(bytes(data))
    problems = read_episode(path).problems(Session.open(raw).episodes[0].frames)
    assert any("data section CRC" in p for p in problems), problems


def test_a_finished_episode_cut_short_is_named(recorded: Path, tmp_path: Path) -> None:
    raw, path = _copy(recorded, tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 10])
    problems = read_episode(path).problems(Session.open(raw).episodes[0].frames)
    assert any("cut short" in p for p in problems) and any("the manifest says" in p for p in problems), problems


def test_recover_keeps_an_unreadable_file_byte_for_byte(tmp_path: Path) -> None:
    session = Session.open(tmp_path / "raw")
    entry = session.begin("A", 0, 0)
    junk = np.random.default_rng(0).bytes(200_000)
    session.path_of(entry).write_bytes(junk)
    reopened = Session.open(tmp_path / "raw")  # opening recovers
    e = reopened.episodes[0]
    assert e.status == "aborted" and e.quarantined == f"{QUARANTINE}/episode_000000.mcap"
    assert (tmp_path / "raw" / e.quarantined).read_bytes() == junk
    assert "kept in quarantine/episode_000000.mcap" in (e.reason or "")


def test_recover_keeps_the_original_of_every_file_it_rebuilds(recorded: Path, tmp_path: Path) -> None:
    raw, path = _copy(recorded, tmp_path)
    cut = path.read_bytes()[: path.stat().st_size // 2]
    path.write_bytes(cut)
    session = Session.open(raw)
    session.episodes[0].status = "recording"
    session.save()
    result = runner.invoke(app, ["recover", str(raw), "--json"])
    assert result.exit_code == 0, result.output
    (entry,) = json.loads(result.stdout)
    assert entry["status"] == "recovered" and (raw / entry["quarantined"]).read_bytes() == cut
    assert read_episode(path).complete and read_episode(path).problems(entry["frames"]) == []


def _synthetic_session(tmp_path: Path, n: int = 4) -> Path:
    session = Session.open(tmp_path / "raw")
    for i in range(n):
        write_episode(session, "ABC"[i % 3], regular(3.0))
    return tmp_path / "raw"


def test_build_refuses_a_damaged_episode_unless_told_to_skip_it(tmp_path: Path) -> None:
    raw = _synthetic_session(tmp_path)
    _flip(raw / "episode_000002.mcap", 0.5)
    result = runner.invoke(app, ["build-dataset", str(raw), "--out", str(tmp_path / "DS")])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "episode_000002.mcap: damaged" in lines[0] and "--skip-damaged" in lines[0]
    assert not (tmp_path / "DS").exists()
    args = ["build-dataset", str(raw), "--out", str(tmp_path / "DS"), "--skip-damaged", "--json", *FAST_VIDEO_ARGS]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert [d["episode"] for d in summary["dropped"]] == ["raw/episode_000002"]
    assert "damaged" in summary["dropped"][0]["reason"] and sum(summary["episodes"].values()) == 3
    assert "raw/episode_000002" in (tmp_path / "DS" / "README.md").read_text()


def test_build_names_a_missing_or_short_episode(tmp_path: Path) -> None:
    raw = _synthetic_session(tmp_path)
    (raw / "episode_000001.mcap").rename(tmp_path / "moved.mcap")
    result = runner.invoke(app, ["build-dataset", str(raw), "--out", str(tmp_path / "DS")])
    assert result.exit_code == 2 and "episode_000001.mcap: missing (the session manifest lists it" in result.stderr
    (tmp_path / "moved.mcap").rename(raw / "episode_000001.mcap")
    path = raw / "episode_000003.mcap"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 10])
    result = runner.invoke(app, ["build-dataset", str(raw), "--out", str(tmp_path / "DS")])
    assert result.exit_code == 2 and "episode_000003.mcap: damaged" in result.stderr and "cut short" in result.stderr


def test_label_phases_names_a_damaged_episode_and_labels_the_rest(recorded: Path, tmp_path: Path) -> None:
    raw, path = _copy(recorded, tmp_path)
    record_sim_session(raw, SimRecordConfig(task="A", episodes=1, seed=4, max_duration_s=3.0, jpeg_quality=50))
    _flip(path, 0.5)
    result = runner.invoke(app, ["label-phases", str(raw), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert [d["episode"] for d in summary["damaged"]] == ["RAW/episode_000000"]
    assert [r["episode"] for r in summary["episodes"]] == ["RAW/episode_000001"]
    assert f"{path}: damaged, not labelled" in result.stderr
    assert not path.with_suffix(".labels.json").exists()
    result = runner.invoke(app, ["label-phases", str(path)])
    assert result.exit_code == 2 and len(result.stderr.strip().splitlines()) == 1
