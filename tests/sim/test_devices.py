import numpy as np
import pytest

from magvla_data.rig.interfaces import Camera, DeviceLostError, HapticDevice, Manipulator
from magvla_data.sim.devices import SimCamera, SimClock, SimHaptic, SimManipulator, SimManipulatorConfig


def _run(manip: SimManipulator, clock: SimClock, seconds: float, dt: float = 1 / 240) -> list:
    reports = []
    for _ in range(round(seconds / dt)):
        clock.advance(dt)
        manip.advance(dt)
        reports.append(manip.read())
    return reports


def test_sim_devices_implement_the_rig_interfaces() -> None:
    clock = SimClock()
    assert isinstance(SimHaptic("h", clock), HapticDevice)
    assert isinstance(SimManipulator("m", clock, np.zeros(3)), Manipulator)
    assert isinstance(SimCamera("c", clock, lambda: np.zeros((960, 1280, 3), np.uint8)), Camera)


def test_manipulator_respects_speed_and_acceleration_limits() -> None:
    clock = SimClock()
    cfg = SimManipulatorConfig(max_speed_um_s=1000.0, max_acceleration_um_s2=5000.0)
    manip = SimManipulator("m", clock, np.array([1000.0, 1000.0, 0.0]), cfg)
    manip.move_absolute(np.array([4000.0, 1000.0, np.nan]), speed_um_s=5000.0)
    positions = []
    for _ in range(240 * 4):
        clock.advance(1 / 240)
        manip.advance(1 / 240)
        positions.append(manip.position_ticks.copy())
    x = np.array(positions)[:, 0]
    v = np.diff(x) * 240
    a = np.diff(v) * 240
    assert v.max() <= 1000.0 + 1e-6
    assert np.abs(a).max() <= 5000.0 * 1.01  # the final stop happens within one step
    assert x[-1] == pytest.approx(4000.0, abs=0.5)


def test_position_reports_come_every_25_ms_with_sequence_numbers() -> None:
    clock = SimClock()
    manip = SimManipulator("m", clock, np.zeros(3))
    manip.move_relative(np.array([500.0, 0.0, 0.0]), 1000.0)
    reports = _run(manip, clock, 1.0)
    seqs = sorted({r.seq for r in reports})
    assert seqs == list(range(seqs[0], seqs[-1] + 1))
    times = sorted({r.host_ns for r in reports})
    intervals_ms = np.diff(times) / 1e6
    assert 20.0 <= np.median(intervals_ms) <= 30.0


def test_relative_moves_accumulate_and_stop_halts() -> None:
    clock = SimClock()
    manip = SimManipulator("m", clock, np.zeros(3))
    for _ in range(10):
        manip.move_relative(np.array([10.0, 5.0, np.nan]), 2000.0)
    np.testing.assert_allclose(manip.target_ticks, [100.0, 50.0, 0.0])
    _run(manip, clock, 0.02)
    manip.stop()
    here = manip.position_ticks.copy()
    _run(manip, clock, 0.2)
    np.testing.assert_allclose(manip.position_ticks, here)


def test_lost_devices_raise() -> None:
    clock = SimClock()
    haptic, manip = SimHaptic("h", clock), SimManipulator("m", clock, np.zeros(3))
    haptic.lose()
    manip.lose()
    with pytest.raises(DeviceLostError, match="h"):
        haptic.read()
    with pytest.raises(DeviceLostError):
        manip.move_relative(np.ones(3), 100.0)


def test_camera_frames_carry_capture_time_and_sequence() -> None:
    clock = SimClock()
    camera = SimCamera("c", clock, lambda: np.zeros((960, 1280, 3), np.uint8))
    clock.advance(1 / 30)
    f1 = camera.read()
    clock.advance(1 / 30)
    f2 = camera.read()
    assert (f1.seq, f2.seq) == (1, 2)
    assert f2.host_ns - f1.host_ns == pytest.approx(1e9 / 30, abs=1)
    assert f1.image.shape == (960, 1280, 3) and f1.image.dtype == np.uint8
