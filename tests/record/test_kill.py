"""A recorder killed with SIGKILL at random moments loses at most 1 s of the episode in flight and nothing else."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from magvla_data.record.reader import read_episode
from magvla_data.record.session import Session

CHILD = Path(__file__).with_name("_child.py")


def _run_and_kill(out: Path, kill_episode: int, kill_at_s: float) -> tuple[int, float]:
    """Start the recorder, SIGKILL it once it reports (kill_episode, >= kill_at_s); returns the last report."""
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    proc = subprocess.Popen([sys.executable, str(CHILD), str(out), "3"], stdout=subprocess.PIPE, text=True, env=env)
    last = (-1, 0.0)
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith("done"):
            break
        k, t = line.split()
        last = (int(k), float(t))
        if last[0] == kill_episode and last[1] >= kill_at_s:
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, "the recorder finished before it could be killed"
    return last


@pytest.mark.slow
@pytest.mark.parametrize("trial", range(4))
def test_sigkill_loses_at_most_one_second_of_the_episode_in_flight(tmp_path: Path, trial: int) -> None:
    rng = np.random.default_rng(trial)
    kill_episode = int(rng.integers(0, 2))
    kill_at = float(rng.uniform(0.3, 5.5))
    out = tmp_path / "raw"
    k, t_reported = _run_and_kill(out, kill_episode, kill_at)

    session = Session.open(out)  # opening recovers
    statuses = [e.status for e in session.episodes]
    assert statuses[:k] == ["timeout"] * k  # 6 s episodes end at --max-duration
    for entry in session.episodes[:k]:  # earlier episodes are intact and finished
        episode = read_episode(session.path_of(entry), with_frames=False)
        assert episode.complete and len(episode.frames) == entry.frames == 180
    inflight = session.episodes[k]
    assert inflight.status == "recovered"
    episode = read_episode(session.path_of(inflight), with_frames=True)
    assert episode.complete  # rebuilt with an index
    kept_until_s = (episode.last_log_ns - episode.meta["start_host_ns"]) / 1e9
    assert kept_until_s >= t_reported - 1.0, (kept_until_s, t_reported)
    frames_kept = len(episode.frames)
    assert frames_kept >= int((t_reported - 1.0) * 30) - 1
    episode.frames[-1].decode()  # the last kept frame is whole
    kept = out / (inflight.quarantined or "")
    assert inflight.quarantined and kept.is_file()  # recovery deletes nothing: the original bytes stay aside
    assert len(statuses) == k + 1


@pytest.mark.slow
@pytest.mark.realtime  # a wall-clock bound: run apart from the rest (Makefile)
@pytest.mark.parametrize("kill_after_s", [1.3, 2.9])
def test_sigkill_of_the_hardware_recorder_loses_at_most_a_quarter_second(tmp_path: Path, kill_after_s: float) -> None:
    """`magvla record --backend hardware` (its code path, on the simulated rig) killed with SIGKILL mid-episode: the
    recovered episode holds everything up to 0.25 s before the kill (the master clock is CLOCK_MONOTONIC, the same
    in both processes). Frames and state streams alike."""
    import time

    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(root))
    out = tmp_path / "RAW"
    config = root / "docs" / "examples" / "rig-simulated.yaml"
    args = ["record", "--backend", "hardware", "--config", str(config), "--episodes", "1", "--out", str(out)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "cli.main", *args], stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, env=env
    )
    assert proc.stderr is not None
    said = []
    for line in proc.stderr:  # the scripted operator starts the episode with the episode button
        said.append(line)
        if line.startswith("recording episode 0"):
            break
    time.sleep(kill_after_s)
    killed_ns = time.monotonic_ns()
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, "".join(said) + proc.stderr.read()

    session = Session.open(out)  # opening recovers
    (entry,) = session.episodes
    assert entry.status == "recovered"
    episode = read_episode(session.path_of(entry), with_frames=True)
    topics = ("/manipulator/left", "/command/right", "/haptic/left", "/sim/ground_truth")
    lost_s = {t: (killed_ns - max(m["host_ns"] for m in episode.topics[t])) / 1e9 for t in topics}
    lost_s["frames"] = (killed_ns - episode.frames[-1].host_ns) / 1e9
    # every stream's loss in one message (whether one stream stopped or the whole recorder fell behind), and what
    # the recorder said after the episode started
    why = f"lost before the kill (s): {lost_s}; the recorder said: {proc.stderr.read()[-1500:]!r}"
    assert all(lost_s[t] <= 0.25 for t in topics) and lost_s["frames"] <= 0.25 + 1 / 30, why  # + a frame period
    episode.frames[-1].decode()
