"""Every gap in time is on the record (sink.py): a stopped recorder leaves a stall event with its length, counted
in the end record and in ``magvla episodes``, and the episode's duration is the span of its file."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from magvla_data.contract import STALL_S
from magvla_data.record.reader import read_episode
from magvla_data.record.session import Session
from magvla_data.record.sink import RecordSink
from magvla_data.record.writer import EPISODE_META_KEYS, EpisodeWriter
from magvla_data.rig.interfaces import CameraFrame

ROOT = Path(__file__).resolve().parents[2]


def _writer(path: Path) -> EpisodeWriter:
    meta = {k: None for k in EPISODE_META_KEYS} | {"format_version": 1, "episode_index": 0, "task": "A"}
    return EpisodeWriter(path, meta | {"software_version": "test", "start_host_ns": 0, "um_per_tick": 1.0})


@pytest.mark.parametrize("threaded", [False, True])
def test_a_gap_in_every_stream_is_a_stall_event_with_its_length(tmp_path: Path, threaded: bool) -> None:
    writer = _writer(tmp_path / "ep.mcap")
    sink = RecordSink(writer, threaded=threaded)
    image = np.zeros((8, 8, 3), np.uint8)
    times_s = [*np.arange(0.0, 1.0, 1 / 30), *np.arange(3.0, 4.0, 1 / 30)]  # nothing at all from 1.0 to 3.0 s
    for i, t in enumerate(times_s):
        host = round(t * 1e9)
        sink.frame(CameraFrame(host_ns=host, seq=i + 1, image=image))
        sink.json("/manipulator/left", {"host_ns": host + 1000, "seq": i, "position_ticks": [0.0, 0.0, 0.0]}, seq=i)
    # a stream that keeps going while the camera stops is no recorder stall (the camera's own gap is another count)
    for i, t in enumerate(np.arange(4.0, 6.0, 0.01)):
        sink.json("/manipulator/left", {"host_ns": round(t * 1e9), "seq": 1000 + i, "position_ticks": [0.0] * 3})
    sink.close()
    assert sink.stalls == 1
    writer.close(
        {"status": "complete", "reason": None, "end_host_ns": 6 * 10**9, "frames": len(times_s), "dropped_frames": 0}
        | {"camera_stalls": 0, "stalls": sink.stalls, "summary": None}
    )
    episode = read_episode(tmp_path / "ep.mcap", with_frames=False)
    stalls = [e for e in episode.topics["/events"] if e["kind"] == "stall"]
    assert len(stalls) == 1 and stalls[0]["detail"]["duration_s"] == pytest.approx(2.0 + 1 / 30, abs=2e-3)
    assert episode.end["stalls"] == 1


def test_gaps_up_to_the_threshold_and_out_of_order_times_are_not_stalls(tmp_path: Path) -> None:
    sink = RecordSink(_writer(tmp_path / "ep.mcap"), threaded=False)
    for host_ns in (0, int(STALL_S * 1e9), int(STALL_S * 1e9) - 5, int(2 * STALL_S * 1e9)):
        sink.json("/events", {"host_ns": host_ns, "kind": "x", "detail": {}})
    assert sink.stalls == 0


@pytest.mark.slow
def test_a_stopped_realtime_recorder_records_the_gap_and_the_files_span(tmp_path: Path) -> None:
    """``magvla record --realtime`` frozen by SIGSTOP for 2 s, as a stalled process or a hung USB read would be."""
    raw = tmp_path / "RAW"
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "cli.main", "record", "--out", str(raw), "--realtime", "--max-duration", "4"]
    proc = subprocess.Popen([*cmd, "--seed", "3"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not (raw / "episode_000000.mcap").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)
        proc.send_signal(signal.SIGSTOP)
        time.sleep(2.0)
        proc.send_signal(signal.SIGCONT)
        assert proc.wait(timeout=120) == 0
    finally:
        proc.kill()
    session = Session.open(raw, create=False)
    entry = session.episodes[0]
    episode = read_episode(session.path_of(entry), with_frames=False)
    stalls = [e for e in episode.topics["/events"] if e["kind"] == "stall"]
    # the frozen 2 s, once; a loaded CI machine can starve the recorder for a real stall of its own too (0.9 s seen),
    # which it must mark as well, or right beside the frozen one, which then reads longer (2.86 s seen)
    frozen = [e for e in stalls if 1.8 <= e["detail"]["duration_s"] <= 4.0]
    assert len(frozen) == 1 and all(e["detail"]["duration_s"] < 1.8 for e in stalls if e not in frozen), stalls
    span_s = (episode.last_log_ns - int(episode.meta["start_host_ns"])) / 1e9
    # --max-duration is the master clock's (the wall's), the frozen time included, as on the lab rig; the simulator
    # went on from where it was (a stall beyond its 0.25 s catch-up is lost to it, not made up in a jump)
    assert entry.duration_s == pytest.approx(span_s, abs=0.1) and 4.0 <= entry.duration_s < 4.0 + 1.0
    assert entry.summary is not None and entry.summary["duration_s"] < entry.duration_s - 1.0
    rows = json.loads(
        subprocess.run([*cmd[:3], "episodes", str(raw), "--json"], env=env, capture_output=True, text=True).stdout
    )["episodes"]
    assert rows[0]["stalls"] == len(stalls)
