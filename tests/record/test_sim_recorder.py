from pathlib import Path

import numpy as np
import pytest

from magvla_data.record.reader import read_episode
from magvla_data.record.session import Session
from magvla_data.record.sim_recorder import FaultPlan, SimRecordConfig, record_sim_session
from magvla_data.record.writer import DiskFullError
from magvla_data.sim.episode import run_episode
from magvla_data.sim.rig import SimRigConfig


def _record(tmp_path: Path, **kw) -> tuple[Session, list]:
    cfg = SimRecordConfig(**({"task": "A", "episodes": 1, "seed": 0, "max_duration_s": 5.0, "jpeg_quality": 50} | kw))
    results = record_sim_session(tmp_path / "raw", cfg)
    return Session.open(tmp_path / "raw"), results


def test_recording_does_not_change_the_simulation(tmp_path: Path, computed_once) -> None:
    session, _ = _record(tmp_path, seed=4, max_duration_s=60.0)
    # the plain simulation of the same seed (shared with tests/sim/test_episode.py's operator checks)
    plain = computed_once("operator-A-4", lambda: run_episode(SimRigConfig(task="A", seed=4))).to_dict()
    recorded = session.episodes[0].summary
    assert recorded is not None
    # the same physics step for step (the rig's loop drives the simulator's devices); the loop ends the episode at
    # its control tick, at most one physics step after the simulation alone would
    ending = ("frames", "duration_s", "physics_steps")
    assert {k: recorded[k] for k in plain if k not in ending} == {k: v for k, v in plain.items() if k not in ending}
    assert 0 <= recorded["physics_steps"] - plain["physics_steps"] <= 1
    assert recorded["duration_s"] == pytest.approx(plain["duration_s"], abs=1 / 240 + 1e-9)
    assert recorded["transport_success"]


@pytest.mark.parametrize(("kind", "arm"), [("manipulator_lost", 1), ("haptic_lost", 0)])
def test_lost_device_stops_all_motion_and_keeps_the_episode_as_aborted(tmp_path: Path, kind: str, arm: int) -> None:
    session, _ = _record(tmp_path, episodes=2, faults=(FaultPlan(kind, episode=0, at_s=3.0, arm=arm),))
    first, second = session.episodes
    assert first.status == "aborted" and "lost" in (first.reason or "")
    assert second.status == "timeout"  # the session goes on with a fresh rig (5 s: ended by --max-duration)
    episode = read_episode(session.path_of(first), with_frames=False)
    assert episode.complete and episode.end is not None and episode.end["status"] == "aborted"
    assert episode.last_log_ns / 1e9 == pytest.approx(3.0, abs=0.05)
    kinds = [e["kind"] for e in episode.topics["/events"]]
    assert "abort" in kinds
    # after the fault, no further commands: the last manipulator reports show both arms at rest
    other = "left" if arm == 1 else "right"
    last = episode.topics[f"/manipulator/{other}"][-1]
    assert last["host_ns"] / 1e9 <= 3.0 + 1e-6


def test_camera_stall_longer_than_half_a_second_is_marked(tmp_path: Path) -> None:
    session, _ = _record(
        tmp_path,
        faults=(
            FaultPlan("camera_stall", at_s=1.0, duration_s=0.8),
            FaultPlan("camera_stall", at_s=3.0, duration_s=0.3),
        ),
    )
    episode = read_episode(session.path_of(session.episodes[0]), with_frames=False)
    stalls = [e for e in episode.topics["/events"] if e["kind"] == "camera_stall"]
    assert len(stalls) == 1 and episode.end is not None and episode.end["camera_stalls"] == 1
    frame_ns = np.array([f.host_ns for f in episode.frames])
    since = stalls[0]["detail"]["since_ns"]  # the last frame before it; the next one came 0.8 s of frames later
    assert since in frame_ns and (frame_ns[frame_ns > since][0] - since) / 1e9 == pytest.approx(0.8 + 1 / 30, abs=0.04)
    assert np.diff(frame_ns).max() / 1e9 == pytest.approx(0.8 + 1 / 30, abs=0.04)


def _cargo_track(session: Session) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    episode = read_episode(session.path_of(session.episodes[0]), with_frames=False)
    gt = episode.topics["/sim/ground_truth"]
    t_s = (np.array([g["host_ns"] for g in gt]) - episode.meta["start_host_ns"]) / 1e9
    return t_s, np.array([g["cargo_xy_um"] for g in gt]), np.array([g["phase"] for g in gt])


def test_a_cargo_drift_carries_the_cargo_along_the_channel_before_the_robot_comes(tmp_path: Path) -> None:
    from magvla_data.record.sim_recorder import DRIFT_UM_S

    session, _ = _record(tmp_path, faults=(FaultPlan("cargo_drift", at_s=0.5, duration_s=1.0),))
    t_s, cargo, phase = _cargo_track(session)
    before, after = cargo[np.searchsorted(t_s, 0.5)], cargo[np.searchsorted(t_s, 2.0)]
    assert np.linalg.norm(after - before) == pytest.approx(DRIFT_UM_S * 1.0, rel=0.15)  # then it rests
    assert np.linalg.norm(cargo[np.searchsorted(t_s, 2.5)] - after) < 2.0
    assert (phase[t_s <= 2.5] == 0).all()  # the robot did not push it: still the approach


def test_a_cargo_stick_holds_the_cargo_where_it_is(tmp_path: Path) -> None:
    session, _ = _record(
        tmp_path,
        faults=(FaultPlan("cargo_drift", at_s=0.2, duration_s=1.0), FaultPlan("cargo_stick", at_s=0.7, duration_s=1.0)),
    )
    t_s, cargo, _ = _cargo_track(session)
    held = cargo[(t_s >= 0.72) & (t_s < 1.7)]
    assert len(held) > 10 and np.ptp(held, axis=0).max() < 1e-6  # the drift pushed it, the stick held it
    assert np.linalg.norm(cargo[np.searchsorted(t_s, 1.2)] - cargo[np.searchsorted(t_s, 0.3)]) > 50


def test_disk_full_ends_the_session_with_earlier_episodes_intact(tmp_path: Path) -> None:
    cfg = SimRecordConfig(
        task="A",
        episodes=3,
        seed=0,
        max_duration_s=2.0,
        jpeg_quality=50,
        faults=(FaultPlan("disk_full", episode=1, at_s=1.0),),
    )
    with pytest.raises(DiskFullError):
        record_sim_session(tmp_path / "raw", cfg)
    session = Session.open(tmp_path / "raw")  # opening recovers the episode the full disk interrupted
    assert [e.status for e in session.episodes] == ["timeout", "recovered"]
    assert session.episodes[1].reason is not None and session.episodes[1].reason.startswith("the disk filled up")
    assert read_episode(session.path_of(session.episodes[0])).complete


def test_realtime_pacing_follows_the_wall_clock(tmp_path: Path) -> None:
    import time

    start = time.monotonic()
    session, results = _record(tmp_path, realtime=True, max_duration_s=1.5)
    assert time.monotonic() - start >= 1.5
    episode = read_episode(session.path_of(session.episodes[0]), with_frames=False)
    assert episode.meta["clock_offsets"]["master_clock"] == "time.monotonic_ns"
    t = np.array([f.host_ns for f in episode.frames]) / 1e9
    # paced to the wall clock: frames never closer than 1/30 s in real time. How close to exactly 1/30 they come
    # is the machine's: with both cores loaded by the other worker and a LeRobot recording's image writers, a
    # fresh-clone CI run gave a median of 46 ms. The 30 Hz beat itself is tested on an injected clock below, the
    # jitter on an idle machine is benchmarked (benchmarks/record_loop.py).
    assert np.median(np.diff(t)) >= 1 / 30 - 0.002
    # never faster than real time; slower only by time a loaded machine lost (the loop re-anchors, no bursts)
    assert 1.5 - 1 / 30 - 0.01 <= t[-1] - t[0] <= 3 * 1.5
    assert episode.end is not None and episode.end["dropped_frames"] == 0


def test_the_simulated_touch_gets_an_optional_magnetic_force_cue(tmp_path: Path) -> None:
    session, _ = _record(tmp_path, max_duration_s=3.0, force_cue_n_per_un=0.05)
    episode = read_episode(session.path_of(session.episodes[0]), with_frames=False)
    for arm in ("left", "right"):
        forces = np.array([m["force_n"] for m in episode.topics[f"/haptic_force/{arm}"]])
        engaged = np.array([m["engaged"] for m in episode.topics[f"/haptic_force/{arm}"]])
        assert len(forces) == len(episode.topics[f"/haptic/{arm}"])  # one per control tick
        assert np.linalg.norm(forces, axis=1).max() <= 0.5 + 1e-9 and np.abs(forces[~engaged]).max(initial=0) == 0
        assert np.linalg.norm(forces[engaged], axis=1).max() > 0
    plain, _ = _record(tmp_path / "plain", max_duration_s=1.0)
    episode = read_episode(plain.path_of(plain.episodes[0]), with_frames=False)
    assert all(m["force_n"] == [0.0, 0.0, 0.0] for m in episode.topics["/haptic_force/left"])  # off by default


class _WallClock:
    """A wall clock that moves only when slept on (and 1 µs per reading, so spinning ends); ``stall_at_s``: the
    one sleep after that wall time wakes ``stall_s`` late (a starved process)."""

    def __init__(self, stall_at_s: float, stall_s: float) -> None:
        self.now = 5_000_000_000
        self.stall_at_ns, self.stall_ns = self.now + round(stall_at_s * 1e9), round(stall_s * 1e9)

    def now_ns(self) -> int:
        self.now += 1_000
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += round(seconds * 1e9)
        if self.stall_ns and self.now >= self.stall_at_ns:
            self.now += self.stall_ns
            self.stall_ns = 0


def test_realtime_pacing_on_an_injected_clock_keeps_30_hz_and_loses_a_stall_without_a_burst(tmp_path: Path) -> None:
    """The loop stalls 0.2 s once (a starved process): the simulated world goes on meanwhile (the simulator follows
    the wall clock), the missed control ticks are dropped and counted, the frames of the stall are lost like a
    camera's, and afterwards frames and ticks come on their beat again, never in a burst."""
    clock = _WallClock(stall_at_s=0.6, stall_s=0.2)
    cfg = SimRecordConfig(task="A", episodes=1, seed=0, max_duration_s=1.5, jpeg_quality=50, realtime=True)
    results = record_sim_session(tmp_path / "raw", cfg, wall_clock=(clock.now_ns, clock.sleep))
    session = Session.open(tmp_path / "raw")
    episode = read_episode(session.path_of(session.episodes[0]), with_frames=False)
    gaps_ms = np.diff([f.host_ns for f in episode.frames]) / 1e6
    stalls = [e for e in episode.topics["/events"] if e["kind"] == "control_stall"]
    assert len(stalls) == 1 and results[0].dropped_ticks == stalls[0]["detail"]["dropped_ticks"] == 24  # 0.2 s
    assert len(gaps_ms) == 44 - 6  # 1.5 s of 30 Hz frames (45) less the six the stall took
    late = np.flatnonzero(gaps_ms > 40)
    assert len(late) == 1 and 200 < gaps_ms[late[0]] < 240  # the stall is lost once, like a camera's gap
    on_time = np.delete(gaps_ms, late)
    assert np.all(np.abs(on_time - 1000 / 30) < 0.5)  # every other frame on the 30 Hz beat: no catching up
