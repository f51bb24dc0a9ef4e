"""A rig of mixed parts (rig/simulated.py): any device in rig.yaml can be the simulator's, and the hardware code path
(``HardwareRig``, the hardware recorder, the rig's control loop) runs unchanged over it."""

import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from magvla_data.labels import label_episode
from magvla_data.labels.labeller import ground_truth_phase
from magvla_data.record.hw_recorder import HardwareRecordConfig, record_hardware_session
from magvla_data.record.reader import read_episode
from magvla_data.rig.config import RigConfigError, load_rig_config
from magvla_data.rig.hardware import HardwareRig, open_rig
from magvla_data.rig.simulated import SimulatedCamera, SimulatedManipulator, SimulatedTouch

DOCS = Path(__file__).resolve().parents[2] / "docs" / "examples"
SIMULATED = DOCS / "rig-simulated.yaml"


def _rig_yaml(tmp_path: Path, **sections: object) -> Path:
    """The all-simulated example with some sections replaced."""
    data = yaml.safe_load(SIMULATED.read_text()) | sections
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_every_device_of_the_example_is_simulated_and_opens_behind_the_device_interfaces() -> None:
    config = load_rig_config(SIMULATED)
    assert config.simulated and all(m.simulated for m in config.manipulators) and config.camera.simulated
    before = time.monotonic_ns()
    with open_rig(SIMULATED) as rig:
        assert all(isinstance(m, SimulatedManipulator) for m in rig.manipulators)
        assert all(isinstance(d, SimulatedTouch) for d in rig.haptics.devices)
        assert isinstance(rig.camera, SimulatedCamera)
        first = rig.manipulators[0].read()
        frame = rig.camera.read()
        assert frame.image.shape == (960, 1280, 3)
        # stamped with the master clock: a report when the simulated uMp made it, a frame when it was drawn
        assert before <= first.host_ns <= frame.host_ns <= time.monotonic_ns()
        assert rig.mappings[0].command_ticks == pytest.approx(first.position_ticks[:2])  # starts where the arm is


def test_the_physics_goes_on_while_the_camera_draws_a_scenes_first_frame(monkeypatch: pytest.MonkeyPatch) -> None:
    """A scene's first frame draws the renderer's static layers (~0.5 s, more on a loaded machine): outside the
    simulator's lock, so the arms' reports keep coming meanwhile. Under the lock, the manipulators' streams stopped
    for that long (the ~0.95 s of /manipulator messages tests/record/test_kill.py saw lost in some CI runs fits)."""
    from magvla_data.sim import render

    original = render.Renderer._static_layers

    def slow(self):  # noqa: ANN001, ANN202
        time.sleep(0.6)
        return original(self)

    monkeypatch.setattr(render, "_STATIC", {})
    monkeypatch.setattr(render.Renderer, "_static_layers", slow)
    with open_rig(SIMULATED) as rig:
        rig.camera.sim.rig._renderer = None  # this scene's first frame is still to be drawn
        drawing = threading.Thread(target=rig.camera.read)
        drawing.start()
        time.sleep(0.05)
        seqs = set()
        while drawing.is_alive():
            seqs.add(rig.manipulators[0].read().seq)
            time.sleep(0.005)
        drawing.join()
    assert len(seqs) >= 8, f"{len(seqs)} manipulator reports while the first frame was drawn (0.6 s at 40 Hz: ~24)"


@pytest.mark.parametrize(
    ("sections", "message"),
    [
        ({"manipulators": {"left": "simulated", "right": {"device_id": 2}}}, "simulate both manipulators or neither"),
        (
            {"manipulators": {"left": {"device_id": 1}, "right": {"device_id": 2}}},
            "a simulated Touch or camera needs simulated manipulators",
        ),
        ({"haptics": {"left": "simulated", "right": {"name": "Right Touch"}}}, "simulate both haptic devices"),
        ({"camera": "simulatd"}, "camera: expected a mapping"),
        ({"simulator": {"task": "D"}}, "simulator: task must be one of A, B, C, got 'D'"),
        ({"manipulators": {"left": {}, "right": "simulated"}}, "device_id must be >= 0 (or the manipulator simulated)"),
    ],
)
def test_a_rig_config_that_mixes_parts_wrongly_is_one_line_naming_the_file(
    tmp_path: Path, sections: dict, message: str
) -> None:
    path = _rig_yaml(tmp_path, **sections)
    with pytest.raises(RigConfigError) as caught:
        load_rig_config(path)
    assert str(path) in str(caught.value) and message in str(caught.value) and "\n" not in str(caught.value)


def test_real_touch_devices_over_a_simulated_rig(tmp_path: Path, openhaptics_sdk) -> None:
    """An operator practising with their own hands: the real pyOpenHaptics over its C stand-in drives the
    simulator's arms through the rig's teleop mapping."""
    path = _rig_yaml(tmp_path, haptics={"left": {"name": "Left Touch"}, "right": {"name": "Right Touch"}})
    with open_rig(path) as rig:
        assert type(rig.haptics).__name__ == "TouchPair" and rig.simulator is not None
        assert not rig.simulator.operator_on  # the hands are the operator's own
        start = rig.manipulators[0].read().position_ticks[:2].copy()
        openhaptics_sdk.set("Left Touch", [0.0, 0.0, 0.0], 1)  # clutch held
        openhaptics_sdk.wait_frames()
        rig.teleop.tick(1 / 120)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:  # the hand moves 2 mm in x: 400 ticks at 200 ticks/mm
            openhaptics_sdk.set("Left Touch", [2.0, 0.0, 0.0], 1)
            openhaptics_sdk.wait_frames()
            rig.teleop.tick(1 / 120)
            if rig.manipulators[0].read().position_ticks[0] - start[0] > 390:
                break
            time.sleep(0.01)
        moved = rig.manipulators[0].read().position_ticks[:2] - start
        assert moved[0] == pytest.approx(400, abs=10) and abs(moved[1]) < 10


class _QuitAfter:
    """The keyboard of an unattended rehearsal: ``q`` once ``episodes`` episodes have finished (or at the deadline)."""

    def __init__(self, episodes: int, deadline_s: float) -> None:
        self.episodes, self.deadline = episodes, time.monotonic() + deadline_s
        self.finished = 0
        self.lock = threading.Lock()

    def status(self, message: str) -> None:
        if message.startswith("episode ") and (" complete " in message or " timeout " in message):
            with self.lock:
                self.finished += 1

    def poll(self) -> str | None:
        return "q" if self.finished >= self.episodes or time.monotonic() > self.deadline else None


@pytest.mark.slow
def test_the_hardware_recorder_on_the_simulated_rig_records_episodes_the_labeller_gets_right(tmp_path: Path) -> None:
    """`magvla record --backend hardware` over an all-simulated rig: the scripted operator presses the episode button
    to start; the episode (cut at 9 s, well into the transport) has every stream a hardware episode has plus the
    simulator's truth, and the phase labels reach >= 98 % frame accuracy against it."""
    keys = _QuitAfter(episodes=1, deadline_s=60)
    cfg = HardwareRecordConfig(task="A", operator="rehearsal", max_duration_s=9.0, episodes=1)
    with open_rig(SIMULATED) as rig:
        session = record_hardware_session(tmp_path / "RAW", rig, cfg, keys, on_status=keys.status)
    entry = session.episodes[0]
    assert entry.status == "timeout" and entry.seed == 0
    episode = read_episode(session.path_of(entry))
    assert episode.meta["backend"] == "hardware"
    assert {"/haptic/left", "/command/right", "/manipulator/left", "/haptic_force/left", "/sim/ground_truth"} <= set(
        episode.topics
    )
    # the simulated camera renders on the wall clock at 30 Hz; a loaded 2-core CI machine starves it (23.5 Hz seen),
    # so the rate is held to at least half, and never above the camera's
    assert 15 <= len(episode.frames) / entry.duration_s <= 31
    truth = ground_truth_phase(episode)
    assert truth is not None and truth[0] == 0 and truth[-1] == 1  # approach, then transport
    labels = label_episode(episode)
    assert float(np.mean(np.array(labels.labels) == truth)) >= 0.98


def test_a_hardware_rig_closes_itself_on_every_path(tmp_path: Path) -> None:
    """The rig is a context manager: an error inside stops both arms and closes every device."""
    with pytest.raises(RuntimeError, match="boom"), open_rig(SIMULATED) as rig:
        rig.manipulators[0].move_relative(np.array([500.0, 0.0, np.nan]), 1000.0)
        raise RuntimeError("boom")
    assert rig.simulator is not None and not rig.simulator._thread.is_alive()
    device = rig.simulator.rig.manipulators[0]
    assert np.allclose(device.target_ticks, device.position_ticks)  # stopped where it was
    assert isinstance(rig, HardwareRig)


def test_recording_another_task_than_the_simulated_one_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    from magvla_data.errors import ConfigError

    with open_rig(SIMULATED) as rig, pytest.raises(ConfigError, match="simulates task A, not --task B"):
        record_hardware_session(tmp_path / "RAW", rig, HardwareRecordConfig(task="B"), _QuitAfter(0, 0))
    assert not (tmp_path / "RAW").exists()
