"""Force feedback on the hardware path, over the real pyOpenHaptics and its libHD stand-in: walls in the right frame
and sign, never above max_n, zero when recording stops, when the clutch is released and when a device is lost."""

import dataclasses
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from magvla_data.record.hw_recorder import HardwareRecordConfig, record_hardware_session
from magvla_data.record.reader import read_episode
from magvla_data.rig.config import load_rig_config
from magvla_data.rig.hardware import HardwareRig
from tests.record.keys import ScriptedKeys

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"


def _rig_config(tmp_path: Path):
    rig = yaml.safe_load(EXAMPLE.read_text())
    rig["mapping"]["right"] |= {"workspace_min_ticks": [9990, 9990], "workspace_max_ticks": [10010, 10010]}
    rig["haptics"]["right"]["force_feedback"] = {"stiffness_n_per_mm": 0.5, "damping": 0.0, "max_n": 0.4}
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(rig))
    return dataclasses.replace(load_rig_config(tmp_path / "rig.yaml"), haptic_timeout_s=2.0)


def test_walls_push_back_while_recording_and_stop_with_it(
    tmp_path: Path, sensapex_sdk, openhaptics_sdk, fake_camera
) -> None:
    stop = threading.Event()
    seen: list[tuple[float, np.ndarray]] = []

    def hands() -> None:  # the right hand drifts to -x past its arm's wall; clutch held on both
        t0 = time.monotonic()
        while not stop.is_set():
            t = time.monotonic() - t0
            openhaptics_sdk.set("Left Touch", [0.0, 0.0, 0.0], 1)
            openhaptics_sdk.set("Right Touch", [-6.0 * t, 0.0, 0.0], 1)
            seen.append((t, openhaptics_sdk.rendered_force("Right Touch")))
            time.sleep(0.005)

    rig = HardwareRig(_rig_config(tmp_path))
    thread = threading.Thread(target=hands, daemon=True)
    thread.start()
    try:
        session = record_hardware_session(tmp_path / "raw", rig, HardwareRecordConfig(task="A"), ScriptedKeys(
            [(0.05, "s"), (1.5, "e"), (0.5, "q")]))  # fmt: skip
    finally:
        stop.set()
        thread.join()
        rig.close()
    episode = read_episode(session.path_of(session.episodes[0]))
    right = episode.topics["/haptic_force/right"]
    # A force record at every control tick that was sent. How many ticks a loaded machine lets the loop send in the
    # 1.5 s is the machine's (180 at 120 Hz; loaded 2-core CI runs sent 94 and 11): the test asks what each says.
    assert len(right) == len(episode.topics["/command/right"]) >= 5 and all(m["engaged"] for m in right)
    assert right[-1]["wall_mm"][0] < -0.3  # by the end the hand (6 mm/s to -x) is well past the -x wall
    past = [m for m in right if m["wall_mm"][0] < -0.3]  # past it by more than 0.3 mm: a spring force above 0.15 N
    late = np.array([m["force_n"] for m in past[len(past) // 2 :]])  # the later half (no engage detent left)
    assert (late[:, 0] > 0.1).all() and np.allclose(late[:, 1:], 0.0)  # hand past -x: pushed back along +x
    assert max(np.linalg.norm(m["force_n"]) for m in right) <= 0.4 + 1e-9
    left = np.array([m["force_n"] for m in episode.topics["/haptic_force/left"]])
    assert np.abs(left[:, 0]).max() == 0.0 and left[:, 1].max() > 0  # no wall on the left; its engage detent
    rendered = np.array([f for _, f in seen])
    assert rendered[:, 0].max() > 0.1  # the motors got it (the stand-in renders at hdEndFrame)
    assert np.allclose(rendered[-10:], 0.0)  # after 'e' nothing is recorded and nothing is felt
    assert np.allclose(openhaptics_sdk.rendered_force("Right Touch"), 0.0)


def test_a_lost_device_leaves_no_force_on_the_other(tmp_path: Path, sensapex_sdk, openhaptics_sdk, fake_camera) -> None:
    from magvla_data.rig.touch import TouchPair

    openhaptics_sdk.set("Left Touch", [0.0, 0.0, 0.0], 1)
    pair = TouchPair(("Left Touch", "Right Touch"), stale_s=2.0, max_force_n=0.88)
    try:
        assert openhaptics_sdk.force_enabled("Left Touch") and openhaptics_sdk.force_enabled("Right Touch")
        sent = pair.devices[0].set_force(np.array([0.0, 0.0, 5.0]))
        np.testing.assert_allclose(sent, [0.0, 0.0, 0.88])  # capped below the Touch's continuous force
        deadline = time.monotonic() + 2.0
        while openhaptics_sdk.rendered_force("Left Touch")[2] < 0.8 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert openhaptics_sdk.rendered_force("Left Touch")[2] == pytest.approx(0.88)
        openhaptics_sdk.fail("Right Touch")
        while pair._failure is None and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(0.02)
        np.testing.assert_allclose(openhaptics_sdk.rendered_force("Left Touch"), 0.0)
        np.testing.assert_allclose(pair.devices[0].set_force(np.array([0.3, 0, 0])), 0.0)  # lost: nothing sent
    finally:
        pair.close()


def test_released_clutch_means_no_wall_force(tmp_path: Path, sensapex_sdk, openhaptics_sdk, fake_camera) -> None:
    rig = HardwareRig(_rig_config(tmp_path))
    try:
        openhaptics_sdk.set("Right Touch", [0.0, 0.0, 0.0], 1)
        time.sleep(0.01)
        rig.render_forces(rig.teleop.tick(0.01), recording=True)
        openhaptics_sdk.set("Right Touch", [-30.0, 0.0, 0.0], 0)  # far past the wall, clutch released
        time.sleep(0.05)
        for _ in range(3):
            time.sleep(0.02)
            forces = rig.render_forces(rig.teleop.tick(0.01), recording=True)
        np.testing.assert_allclose(forces[1][0], 0.0)  # after the 30 ms release detent: nothing
    finally:
        rig.close()
