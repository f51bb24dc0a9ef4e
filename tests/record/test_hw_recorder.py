"""The hardware recorder on the real sensapex and pyOpenHaptics over their C stand-ins, and a cv2.VideoCapture fake."""

import contextlib
import dataclasses
import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from magvla_data.record.hw_recorder import HardwareRecordConfig, record_hardware_session
from magvla_data.record.reader import read_episode
from magvla_data.rig.config import load_rig_config
from magvla_data.rig.hardware import HardwareRig
from magvla_data.rig.interfaces import DeviceLostError
from tests.mocks import fake_cv2_capture
from tests.record.keys import ScriptedKeys

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"


def _move_hands(fake, stop: threading.Event) -> None:
    t0 = time.monotonic()
    while not stop.is_set():
        t = time.monotonic() - t0
        held = {name: b & ~1 for name, b in fake.buttons.items()}  # keep other buttons
        fake.set("Left Touch", [5.0 * np.sin(t), 0.0, 3.0 * np.cos(t)], 1 | held["Left Touch"])  # clutch held
        fake.set("Right Touch", [-4.0 * t, 0.0, 0.0], 1 | held["Right Touch"])
        time.sleep(0.002)


@pytest.fixture
def rig(sensapex_sdk, openhaptics_sdk, fake_camera):
    stop = threading.Event()
    mover = threading.Thread(target=_move_hands, args=(openhaptics_sdk, stop), daemon=True)
    mover.start()
    # The fake Touch scheduler is a Python thread (the real one is OpenHaptics' native servo thread); a 2-core CI
    # machine running two test workers and the video encoder can starve it past the rig's 0.25 s lost-device
    # timeout. The timeout itself is tested in tests/rig/test_touch.py; here the devices must stay "alive".
    config = dataclasses.replace(load_rig_config(EXAMPLE), haptic_timeout_s=2.0)
    rig = HardwareRig(config)
    yield rig, sensapex_sdk, openhaptics_sdk, fake_camera
    stop.set()
    rig.close()


@pytest.mark.realtime  # its 120 Hz loop's tick accounting is a wall-clock bound: run apart from the rest (Makefile)
def test_keyboard_controls_start_next_rerecord_and_quit(tmp_path: Path, rig) -> None:
    hw, devices, _, _ = rig
    keys = ScriptedKeys([(0.1, "s"), (1.0, "n"), (0.7, "r"), (0.6, "e"), (0.2, "q")])
    session = record_hardware_session(tmp_path / "raw", hw, HardwareRecordConfig(task="B", operator="ana"), keys)
    assert [e.status for e in session.episodes] == ["complete", "aborted", "complete"]
    assert session.episodes[1].reason == "re-recorded by the operator"
    episode = read_episode(session.path_of(session.episodes[0]))
    assert episode.complete and episode.meta["backend"] == "hardware" and episode.meta["operator"] == "ana"
    assert episode.meta["rig_config"]["um_per_tick"] == 1.0
    # about 1 s: longer where the machine delivered the 'n' key late, shorter by what a starved loop took between
    # taking the 's' key and opening the episode later in the same tick (a loaded CI machine: 0.978 s)
    span_s = session.episodes[0].duration_s
    assert 0.9 <= span_s < 3.0
    # Every frame the camera gave while the episode was open is in the file, or counted as dropped by the sink (a
    # full writer queue): the camera's own sequence numbers between the first and the last stored frame leave no
    # gap that the count does not explain. Never more frames than the camera's 30 Hz. How many frames a loaded
    # machine lets the camera thread read is the machine's (13.5 a second on a loaded CI run, with no gap at all):
    # the lower bound only asks that the camera ran.
    seqs = np.array([f.seq for f in episode.frames])
    assert episode.end is not None and (np.diff(seqs) > 0).all()
    assert seqs[-1] - seqs[0] + 1 <= len(seqs) + episode.end["dropped_frames"], (seqs, episode.end)
    assert 5 <= len(episode.frames) <= 30 * span_s + 2 + fake_cv2_capture.BUFFERS  # a late reader: the buffered ones
    assert episode.frames[0].decode().shape == (960, 1280, 3)
    haptic = episode.topics["/haptic/left"]
    seqs = [h["seq"] for h in haptic]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # every servo sample is kept: the native rate
    commands = episode.topics["/command/left"]
    # control loop at 120 Hz: a tick is either sent or, when the loop stalled (a loaded machine), logged as dropped
    stalls = [e for e in episode.topics["/events"] if e["kind"] == "control_stall"]
    dropped = sum(e["detail"]["dropped_ticks"] for e in stalls)
    # The loop's clock, whatever the machine's load: never more ticks than the rate allows (no catch-up burst after
    # a stall), and every 120 Hz tick between the first and the last command accounted for, sent or dropped. For
    # FixedRate that is exact up to a period at each end and one per stall (a stall re-anchors at the late wake-up):
    # (n - 1 + D - 2) P <= t_last - t_first <= (n - 1 + D + S + 2) P, D the ticks dropped between the two, S the
    # stalls. (The median interval checked this before; a starved loop's late ticks shift it: 1.155 periods on an
    # otherwise idle fresh-clone CI run with 69 of 114 ticks dropped.) How many ticks a loaded machine lets the
    # loop run is the machine's: the lower bound only asks that the loop ran.
    sent_ns = np.array([c["host_ns"] for c in commands])
    where = f"{len(commands)} sent + {dropped} dropped in {span_s:.3f} s; intervals (ms) {np.diff(sent_ns) / 1e6}"
    assert len(commands) + dropped <= 120 * span_s + 2, where
    between = [e for e in stalls if sent_ns[0] < e["host_ns"] <= sent_ns[-1]]
    ticks = len(commands) - 1 + sum(e["detail"]["dropped_ticks"] for e in between)
    period_ns = 1e9 / 120
    assert (ticks - 2) * period_ns <= sent_ns[-1] - sent_ns[0] <= (ticks + len(between) + 2) * period_ns, where
    assert len(commands) + dropped >= 0.5 * 120 * span_s, where
    assert any(np.abs(c["delta_ticks"]).sum() > 0 for c in commands)
    steps = devices[2].commands("take_step")
    assert steps and all(s[2] <= 1500.0 for s in steps)  # speed limit on every command
    assert [p.name for p in (tmp_path / "raw").glob(".*")] == [".magvla.lock"]  # no temp files, only the lock


def test_episode_button_on_the_touch_toggles_recording(tmp_path: Path, rig) -> None:
    hw, _, fake, _ = rig
    polling, stop = threading.Event(), threading.Event()
    manifest = tmp_path / "raw" / "session.json"
    after_release: list[list[str]] = []

    def statuses() -> list[str]:
        with contextlib.suppress(OSError, ValueError):  # not written yet
            return [e["status"] for e in json.loads(manifest.read_text())["episodes"]]
        return []

    def press() -> None:
        """A press starts the episode, a second ends it. Each is held until the manifest shows it was seen, then
        released long enough to be seen released (a loaded machine starves the stand-in's servo and the loop, so
        a press too short or too soon is retried, never timed)."""
        polling.wait(30)  # the recording loop runs
        for seen in (lambda: statuses() == ["recording"], lambda: statuses() == ["complete"]):
            deadline = time.monotonic() + 30
            while not seen() and time.monotonic() < deadline:
                fake.press("Right Touch", 2)
                held = time.monotonic()
                while not seen() and time.monotonic() - held < 2.0:
                    time.sleep(0.002)
                fake.release("Right Touch", 2)
                fake.wait_frames(5)
                time.sleep(0.2)
            after_release.append(statuses())  # a release toggles nothing
        stop.set()

    threading.Thread(target=press, daemon=True).start()

    class UntilDone:
        def poll(self):
            polling.set()
            return "q" if stop.is_set() else None

    session = record_hardware_session(tmp_path / "raw", hw, HardwareRecordConfig(), UntilDone())
    assert after_release == [["recording"], ["complete"]]
    assert [e.status for e in session.episodes] == ["complete"]


def test_lost_manipulator_stops_both_arms_and_keeps_the_episode(tmp_path: Path, rig) -> None:
    hw, devices, _, _ = rig

    class LoseAfterStart:
        def __init__(self):
            self.t0 = None

        def poll(self):
            self.t0 = self.t0 or time.monotonic()
            elapsed = time.monotonic() - self.t0
            if elapsed > 0.6:
                devices[1].lost = True
            return "s" if elapsed < 0.01 else None

    with pytest.raises(DeviceLostError):
        record_hardware_session(tmp_path / "raw", hw, HardwareRecordConfig(), LoseAfterStart())
    from magvla_data.record.session import Session

    session = Session.open(tmp_path / "raw")
    assert session.episodes[0].status == "aborted" and "lost" in (session.episodes[0].reason or "")
    assert devices[2].commands("stop"), "the other manipulator was stopped at once"
    assert read_episode(session.path_of(session.episodes[0])).complete


@pytest.mark.realtime  # the stall marked only where the camera stopped: a starved reader looks like one (run apart)
def test_camera_stall_is_marked(tmp_path: Path, rig) -> None:
    hw, _, _, capture_cls = rig

    class StallKeys:
        """Start, stall the camera for 1.5 s once 0.3 s have passed, quit 2.0 s after the stall began (long enough
        that a loop starved by a loaded machine for a second still sees it)."""

        def __init__(self):
            self.t0 = None
            self.stalled_at = None

        def poll(self):
            now = time.monotonic()
            self.t0 = self.t0 or now
            if self.stalled_at is None and now - self.t0 > 0.3:
                self.stalled_at = now
                capture_cls.instances[-1].stall_until = now + 1.5
            if now - self.t0 < 0.01:
                return "s"
            return "q" if self.stalled_at is not None and now - self.stalled_at > 2.0 else None

    keys = StallKeys()
    session = record_hardware_session(tmp_path / "raw", hw, HardwareRecordConfig(), keys)
    episode = read_episode(session.path_of(session.episodes[0]), with_frames=False)
    stalls = [e for e in episode.topics["/events"] if e["kind"] == "camera_stall"]
    assert episode.end is not None and episode.end["camera_stalls"] == len(stalls) >= 1
    # Every stall marked is a real one: no frame for more than 0.5 s after the one it names. A loaded machine can
    # starve the camera thread into a stall of its own (a CI run marked two), so the count is not fixed; the
    # injected 0.8 s stall must be among them.
    frame_ns = np.array([f.host_ns for f in episode.frames])
    end_ns = episode.end["end_host_ns"]
    since_ns = [e["detail"]["since_ns"] for e in stalls]
    gaps_s = [(min(frame_ns[frame_ns > t], default=end_ns) - t) / 1e9 for t in since_ns]
    assert all(g > 0.5 for g in gaps_s), gaps_s
    stalled_ns = keys.stalled_at * 1e9
    injected = [g for t, g in zip(since_ns, gaps_s, strict=True) if t <= stalled_ns + 0.1e9 and g >= 0.6]
    assert injected, (stalls, gaps_s)


@pytest.mark.realtime  # on the wall clock: a loaded machine's late tick adds to the 1.2 s gap (1.87 s seen)
def test_a_stopped_hardware_recorder_records_the_gap(tmp_path: Path, rig, monkeypatch) -> None:
    """The hardware recorder's master clock jumps 1.2 s between two loop ticks (the process was stopped, a USB read
    hung): the gap is a ``stall`` event with its length, counted in the end record, and the episode's duration is
    the span of its file. The jump stays under the devices' lost-device timeouts, so the episode goes on."""
    from magvla_data.pacing import WallClock

    hw, _, _, _ = rig
    jump: dict[str, int | None] = {"at": None, "ns": 0}

    first_file = tmp_path / "raw" / "episode_000000.mcap"

    class _JumpingClock(WallClock):  # the rig's master clock, injected
        def now_ns(self) -> int:  # type: ignore[override]
            now = time.monotonic_ns()
            if jump["at"] is None and first_file.exists():
                jump["at"] = now + 600_000_000  # 0.6 s into the episode, however late a loaded machine starts it
            if jump["at"] is not None and now >= jump["at"]:
                jump["ns"] = 1_200_000_000
            return now + jump["ns"]

    monkeypatch.setattr(hw, "clock", _JumpingClock())
    keys = ScriptedKeys([(0.1, "s"), (1.5, "e"), (0.2, "q")])
    session = record_hardware_session(tmp_path / "raw", hw, HardwareRecordConfig(task="B", operator="ana"), keys)
    entry = session.episodes[0]
    episode = read_episode(session.path_of(entry))
    stalls = [e for e in episode.topics["/events"] if e["kind"] == "stall"]
    assert entry.status == "complete" and len(stalls) == 1, [e["kind"] for e in episode.topics["/events"]]
    assert 1.0 <= stalls[0]["detail"]["duration_s"] <= 1.5 and episode.end is not None and episode.end["stalls"] == 1
    span_s = (episode.last_log_ns - int(episode.meta["start_host_ns"])) / 1e9
    assert entry.duration_s == pytest.approx(span_s, abs=0.1)


class _NoKeys:
    def poll(self) -> None:
        return None


def test_on_a_simulated_clock_the_same_loop_records_the_simulators_scenes_in_its_own_thread(tmp_path: Path) -> None:
    """The hardware recorder over an all-simulated rig on a ``SimulatedClock`` (``magvla record --backend sim`` is
    this loop, one rig an episode; tests/record/test_sim_recorder.py pins its physics to the simulation alone, and
    tests/rig/test_stepped.py the next scene after one): the scripted operator's button starts and ends the episode,
    labelled as the simulator's phases say; the simulator, its camera and the writer all step in the loop's thread."""
    from magvla_data.labels.labeller import label_file
    from magvla_data.pacing import SimulatedClock
    from magvla_data.record.session import Session
    from magvla_data.rig.simulated import simulated_rig_config

    threads: set[str] = set()

    def on_status(_msg: str) -> None:
        threads.update(t.name for t in threading.enumerate())

    with HardwareRig(simulated_rig_config("A", seed=5), clock=SimulatedClock()) as rig:
        assert rig.stepped and not rig.simulator._thread.is_alive()
        record_hardware_session(tmp_path / "raw", rig, HardwareRecordConfig(task="A", episodes=1), _NoKeys(), on_status)
    assert not {"magvla-simulator", "magvla-camera", "magvla-writer"} & threads, threads
    session = Session.open(tmp_path / "raw")
    [entry] = session.episodes
    assert (entry.status, entry.seed) == ("complete", 5)
    episode = read_episode(session.path_of(entry))
    assert episode.meta["clock_offsets"]["master_clock"] == "simulated" and episode.end["dropped_frames"] == 0
    frame_ns = np.array([f.host_ns for f in episode.frames])
    np.testing.assert_allclose(np.diff(frame_ns), 1e9 / 30, atol=1e6)  # 30 Hz of simulated time, none lost
    assert 10 < (frame_ns[-1] - frame_ns[0]) / 1e9 < 60 and episode.topics["/sim/ground_truth"]
    assert entry.summary is not None and entry.summary["transport_success"]  # the simulator's own account
    labels = label_file(session.path_of(entry), expected_frames=entry.frames)  # intact, and labelled right
    assert labels.ground_truth is not None and labels.ground_truth["frame_accuracy"] >= 0.98


def test_a_simulated_clock_needs_every_device_simulated_and_a_number_of_episodes(tmp_path: Path) -> None:
    from magvla_data.errors import BadInput, ConfigError
    from magvla_data.pacing import SimulatedClock
    from magvla_data.rig.simulated import simulated_rig_config

    config = simulated_rig_config("A")
    real_camera = dataclasses.replace(config, camera=dataclasses.replace(config.camera, simulated=False))
    with pytest.raises(BadInput, match="every device is simulated"):
        HardwareRig(real_camera, clock=SimulatedClock())
    with HardwareRig(config, clock=SimulatedClock()) as rig, pytest.raises(ConfigError, match="--episodes"):
        record_hardware_session(tmp_path / "raw", rig, HardwareRecordConfig(task="A"), _NoKeys())
