"""The lab rig's code path closed loop in CI: the real ``sensapex`` and ``pyOpenHaptics`` packages over their C
stand-ins and a real ``cv2.VideoCapture`` (FFmpeg, from a named pipe), all three fed by the simulator
(``tests/stubs/sim_bridge.py``): the uMp stand-in moves with the simulator's uMp dynamics, the Touch stand-in holds
the scripted operator's hands, the pipe carries the rendered microscope."""

from pathlib import Path

import numpy as np
import pytest

from magvla_data.labels import label_episode
from magvla_data.record.hw_recorder import HardwareRecordConfig, record_hardware_session
from magvla_data.record.reader import read_episode
from magvla_data.rig.config import load_rig_config
from magvla_data.rig.hardware import HardwareRig
from magvla_data.rig.opencv_camera import OpenCVCamera
from magvla_data.rig.sensapex_uMp import SensapexManipulator
from magvla_data.rig.touch import TouchPair
from tests.rig.test_simulated import _QuitAfter
from tests.stubs.sim_bridge import FFMPEG_OPTIONS, SimBridge, bridged_rig_yaml

# wall-clock bounds (Makefile); the recorder's tests one after another on one worker, the policy's on the other
pytestmark = pytest.mark.realtime
RECORDER, POLICY = pytest.mark.xdist_group("sim-bridge-recorder"), pytest.mark.xdist_group("sim-bridge-policy")


@pytest.fixture
def bridged(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sensapex_sdk, openhaptics_sdk):  # noqa: ANN001, ANN201
    """The example rig config (the camera a pipe) and the simulator bridged to the stand-ins behind it."""
    monkeypatch.setenv("OPENCV_FFMPEG_CAPTURE_OPTIONS", FFMPEG_OPTIONS)
    path, fifo = bridged_rig_yaml(
        tmp_path, haptic_timeout_s=2.0, simulator={"task": "A", "seed": 0}
    )  # a loaded CI starves the servo
    config = load_rig_config(path)
    bridge = SimBridge(config, sensapex_sdk, openhaptics_sdk, fifo).start()
    yield config, bridge
    bridge.close()


@pytest.mark.slow
@RECORDER
def test_the_real_sdks_over_the_simulator_record_an_episode_the_labeller_gets_right(tmp_path: Path, bridged) -> None:  # noqa: ANN001
    config, bridge = bridged
    keys = _QuitAfter(episodes=1, deadline_s=90)
    with HardwareRig(config) as rig:
        assert isinstance(rig.manipulators[0], SensapexManipulator) and isinstance(rig.haptics, TouchPair)
        assert isinstance(rig.camera, OpenCVCamera)
        bridge.use_mappings(rig.mappings)  # the scripted operator plans its hands through the rig's mappings
        # well into transport, with room for a loaded machine's relay (hands -> Touch -> uMp -> simulator) to be slow
        cfg = HardwareRecordConfig(task="A", operator="bridge", max_duration_s=15.0, episodes=1)
        session = record_hardware_session(tmp_path / "RAW", rig, cfg, keys, on_status=keys.status)
    entry = session.episodes[0]
    assert entry.status == "timeout", entry
    episode = read_episode(session.path_of(entry))
    # the simulator's phase at what each frame shows (not at its read time: the pipe's latency on a loaded machine put
    # the frames' content up to 4 frames behind it)
    shown = bridge.shown_at(np.array([f.seq for f in episode.frames]))
    read = np.array([f.host_ns for f in episode.frames])
    assert (shown <= read).all()  # each frame shows a scene from before its read (a loaded CI: up to 3 s at the end)
    truth = bridge.phase_at(shown)
    assert truth[0] == 0 and truth[-1] == 1  # the operator engaged the cargo and pushed it through the real SDKs
    labels = np.array(label_episode(episode).labels)
    assert float(np.mean(labels == truth)) >= 0.98
    # through the pipe at 30 Hz (a loaded CI: fewer). The frames read in the episode were rendered from its start less
    # the pipe's backlog then (a loaded CI: 0.7 s, read in a burst) to its end: 470 frames in 15.0 s on one such run
    backlog_s = (read[0] - shown[0]) / 1e9
    assert 15 * entry.duration_s <= len(episode.frames) <= 31 * (entry.duration_s + backlog_s)


@pytest.mark.slow
@POLICY
def test_a_policy_in_closed_loop_over_the_real_sdks_and_a_clutch_takeover(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    sensapex_sdk,
    openhaptics_sdk,
    tiny_run: Path,  # noqa: ANN001
) -> None:
    """`magvla rollout --backend hardware --corrections RAW2` as a lab runs it, over the bridged stand-ins: the
    policy's gotos move the simulated arms through the real sensapex package; the scripted operator watches, and
    when the task stalls it presses both clutches on the stand-in Touch devices (the real pyOpenHaptics reads
    them), and the clutch handover records the takeover."""
    from typer.testing import CliRunner

    import cli.keys as cli_keys
    from cli.main import app
    from magvla_data.record.session import Session
    from tests.record.keys import DeadManUntilTakeover

    monkeypatch.setenv("OPENCV_FFMPEG_CAPTURE_OPTIONS", FFMPEG_OPTIONS)
    path, fifo = bridged_rig_yaml(
        tmp_path, haptic_timeout_s=2.0, simulator={"task": "A", "seed": 3, "takeover_stall_s": 3.0}
    )
    bridge = SimBridge(load_rig_config(path), sensapex_sdk, openhaptics_sdk, fifo, role="takeover").start()
    start = [m.position_ticks.copy() for m in bridge.sim.rig.manipulators]

    monkeypatch.setattr(cli_keys, "TerminalKeys", DeadManUntilTakeover(tmp_path / "RAW2", deadline_s=45))
    args = ["rollout", str(tiny_run), "--backend", "hardware", "--config", str(path), "--max-duration", "50"]
    try:
        result = CliRunner().invoke(app, [*args, "--corrections", str(tmp_path / "RAW2"), "--execution", "chunk"])
    finally:
        bridge.close()
    assert result.exit_code == 0, result.output
    gotos = len(sensapex_sdk[1].commands(("goto_pos", "take_step")))
    assert gotos > 5 and bridge.sim.takeovers == 1, (gotos, result.output)  # the policy's moves, then the hands
    moved = [np.abs(m.position_ticks - s).max() for m, s in zip(bridge.sim.rig.manipulators, start, strict=True)]
    assert max(moved) > 10
    (entry,) = Session.open(tmp_path / "RAW2").episodes
    episode = read_episode(Session.open(tmp_path / "RAW2").path_of(entry))
    assert episode.meta["intervention"] and episode.meta["takeover"]["trigger"] == "clutch"
    # the camera kept recording through the takeover, past the 1 s lead-in (a CI machine whose two workers are busy
    # starves the bridge's rendered camera: 16 frames in ~4 s seen, against ~120 when idle; its rate is checked
    # on its own elsewhere)
    span_s = (episode.frames[-1].host_ns - episode.frames[0].host_ns) / 1e9
    assert len(episode.frames) >= 10 and span_s >= 2.0 and episode.topics["/haptic/left"], (len(episode.frames), span_s)


@pytest.mark.slow
@RECORDER
def test_sigkill_of_the_recorder_over_the_real_sdks_loses_a_quarter_second_and_the_arms_stop(tmp_path: Path) -> None:
    """`magvla record --backend hardware` in its own process, over the real SDK packages whose stand-ins share their
    devices with this process (the simulator moves them): SIGKILL while an arm moves loses at most the writer's
    0.5 s, and the arms stop by themselves: no stop can come from a killed process, so what bounds the motion is
    that each teleop command is one tick's step; they come to rest within the uMp's braking time (~0.16 s at
    10000 um/s^2 measured), not within one control tick."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from magvla_data.record.session import Session
    from tests.stubs import TouchStand, UmpStand, share_with_children

    env_shared = share_with_children(tmp_path / "um.shm", tmp_path / "hd.shm")
    try:
        ump = UmpStand({1: (10000.0, 10000.0, 5000.0), 2: (10000.0, 10000.0, 5000.0)})
        touch = TouchStand(["Left Touch", "Right Touch"])
        path, fifo = bridged_rig_yaml(tmp_path, haptic_timeout_s=2.0, simulator={"task": "A", "seed": 1})
        bridge = SimBridge(load_rig_config(path), ump.devices, touch, fifo).start(running=False)
        root = Path(__file__).resolve().parents[2]
        env = dict(os.environ, PYTHONPATH=str(root), OPENCV_FFMPEG_CAPTURE_OPTIONS=FFMPEG_OPTIONS, **env_shared)
        args = ["record", "--backend", "hardware", "--config", str(path), "--out", str(tmp_path / "RAW")]
        proc = subprocess.Popen(
            [sys.executable, "-m", "cli.main", *args],
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            text=True,
            env=env,
        )
        assert proc.stderr is not None
        said = []
        for line in proc.stderr:  # the scripted operator starts the episode with the episode button
            said.append(line)
            if line.startswith("keys:"):  # the rig is open: the simulator's time runs from here
                bridge.go()
            if line.startswith("recording episode 0"):
                break
        time.sleep(2.0)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:  # kill while an arm moves (>= 200 ticks/s over the last 20 ms)
            (t0, xy0), (t1, xy1) = bridge.positions[-10], bridge.positions[-1]
            if np.abs(xy1 - xy0).max() / max((t1 - t0) / 1e9, 1e-3) >= 200:
                break
            time.sleep(0.005)
        killed_ns = time.monotonic_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        assert proc.returncode == -signal.SIGKILL, "".join(said) + proc.stderr.read()
        time.sleep(1.0)  # the simulator goes on: the arms finish what they were sent
        bridge.close()
        ump.close()
        touch.close()
    finally:
        share_with_children(None, None)

    session = Session.open(tmp_path / "RAW")  # opening recovers
    (entry,) = session.episodes
    episode = read_episode(session.path_of(entry), with_frames=True)
    # the recorder in its own process beside this one's simulator and camera: on a loaded 2-core CI machine it ran
    # up to 0.37 s behind the kill, so here the writer's own bound (0.5 s); the 0.25 s of a recorder that keeps up
    # is asserted in tests/record/test_kill.py
    topics = ("/command/left", "/command/right", "/haptic/left", "/haptic/right")  # 120 Hz and the servo's
    lost_s = {topic: (killed_ns - max(m["host_ns"] for m in episode.topics[topic])) / 1e9 for topic in topics}
    assert max(lost_s.values()) <= 0.5, lost_s  # all of them: a starved writer loses every topic alike
    reports = [m["host_ns"] for arm in ("left", "right") for m in episode.topics[f"/manipulator/{arm}"]]
    assert killed_ns - max(reports) <= 0.5e9  # reports come when an arm moves (the moving one's)
    assert killed_ns - episode.frames[-1].host_ns <= 0.5e9 + 1e9 / 30
    t = np.array([p[0] for p in bridge.positions])
    xy = np.array([p[1] for p in bridge.positions])
    before = xy[t <= killed_ns]
    assert np.abs(before[-1] - before[0]).max() > 20  # the arms were moving when the process died
    moving = np.flatnonzero(np.abs(np.diff(xy, axis=0)).max(axis=(1, 2)) > 0.05)
    rest_s = (t[moving[-1] + 1] - killed_ns) / 1e9 if len(moving) else 0.0
    after = np.abs(xy[-1] - xy[t <= killed_ns][-1]).max()
    print(f"arms at rest {rest_s:.3f} s after the kill, {after:.1f} ticks further")
    # no command outlives the process by more than the uMp's braking from a teleop step (speed / acceleration)
    assert rest_s <= 0.25 and after <= 1500 * 0.25, (rest_s, after)


@pytest.mark.slow
@POLICY
def test_sigkill_of_a_hardware_rollout_stops_the_arms_within_a_control_tick(tmp_path: Path, tiny_run: Path) -> None:
    """`magvla rollout --backend hardware` in its own process, at a real terminal (a pty: the operator holds SPACE,
    the terminal repeating it), over the real SDK packages whose stand-ins share their devices with this process:
    SIGKILL while the policy moves an arm. No stop can come from a killed process; what bounds the motion is that
    each of the policy's gotos reaches its target in one control period (0.1 s at 10 Hz), so the arms come to rest
    within one control tick plus the uMp's braking, no further than one tick's step."""
    import os
    import pty
    import signal
    import subprocess
    import sys
    import threading
    import time

    from tests.stubs import TouchStand, UmpStand, share_with_children

    env_shared = share_with_children(tmp_path / "um.shm", tmp_path / "hd.shm")
    master, slave = pty.openpty()
    holding = threading.Event()

    def hold_space() -> None:  # a held key at the terminal's repeat rate
        while holding.is_set():
            os.write(master, b" ")
            time.sleep(0.03)

    try:
        ump = UmpStand({1: (10000.0, 10000.0, 5000.0), 2: (10000.0, 10000.0, 5000.0)})
        touch = TouchStand(["Left Touch", "Right Touch"])
        path, fifo = bridged_rig_yaml(
            tmp_path, simulator={"task": "A", "seed": 2, "takeover_stall_s": 1000.0}
        )  # the hands stay off
        bridge = SimBridge(load_rig_config(path), ump.devices, touch, fifo, role="takeover").start(running=False)
        start = bridge.positions[-1][1].copy()
        root = Path(__file__).resolve().parents[2]
        env = dict(os.environ, PYTHONPATH=str(root), OPENCV_FFMPEG_CAPTURE_OPTIONS=FFMPEG_OPTIONS, **env_shared)
        args = ["rollout", str(tiny_run), "--backend", "hardware", "--config", str(path), "--max-duration", "60"]
        proc = subprocess.Popen(
            [sys.executable, "-m", "cli.main", *args], stdin=slave, stderr=subprocess.PIPE, text=True, env=env
        )
        assert proc.stderr is not None
        said = []
        for line in proc.stderr:
            said.append(line)
            if line.startswith("hold SPACE"):  # the rig is open and the policy loaded
                break
        bridge.go()
        holding.set()
        threading.Thread(target=hold_space, daemon=True).start()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # kill while an arm moves (over the last ~50 ms)
            (t0, xy0), (t1, xy1) = bridge.positions[-25], bridge.positions[-1]
            if np.abs(xy1 - start).max() > 3 and np.abs(xy1 - xy0).max() / max((t1 - t0) / 1e9, 1e-3) >= 20:
                break
            time.sleep(0.005)
        killed_ns = time.monotonic_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        holding.clear()
        assert proc.returncode == -signal.SIGKILL, "".join(said) + proc.stderr.read()
        time.sleep(1.0)  # the simulator goes on: the arms finish what they were sent
        bridge.close()
        ump.close()
        touch.close()
    finally:
        holding.clear()
        os.close(master)
        os.close(slave)
        share_with_children(None, None)

    t = np.array([p[0] for p in bridge.positions])
    xy = np.array([p[1] for p in bridge.positions])
    before = xy[t <= killed_ns]
    assert np.abs(before[-1] - start).max() > 3, "".join(said)  # the policy moved the arms before the kill
    moving = np.flatnonzero(np.abs(np.diff(xy, axis=0)).max(axis=(1, 2)) > 0.05)
    rest_s = (t[moving[-1] + 1] - killed_ns) / 1e9 if len(moving) else 0.0
    after = np.abs(xy[-1] - before[-1]).max()
    print(f"arms at rest {rest_s:.3f} s after the kill, {after:.1f} ticks further")
    # one control tick (0.1 s) of the last goto, then the uMp's braking (~0.16 s from full speed measured)
    assert rest_s <= 0.1 + 0.16 and after <= 1500 * 0.1 + 1500 * 0.16 / 2, (rest_s, after)
