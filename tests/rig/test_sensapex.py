import numpy as np
import pytest

from magvla_data.rig.config import ManipulatorConfig
from magvla_data.rig.interfaces import DeviceLostError
from magvla_data.rig.sensapex_uMp import HardwareSDKMissing, SensapexManipulator, import_sensapex, open_ump

CFG = ManipulatorConfig(
    device_id=1,
    max_speed_um_s=1500.0,
    max_acceleration_um_s2=8000.0,
    workspace_min_ticks=(1000.0, 1000.0, 0.0),
    workspace_max_ticks=(19000.0, 19000.0, 20000.0),
)


def _manip(um_per_tick: float = 1.0) -> SensapexManipulator:
    return SensapexManipulator("left", open_ump("169.254.255.255", 0), CFG, um_per_tick)


def test_positions_are_converted_from_um_to_ticks(sensapex_sdk) -> None:
    m = _manip(um_per_tick=0.5)
    np.testing.assert_allclose(m.read().position_ticks, [20000.0, 20000.0, 10000.0])
    m.close()


def test_relative_moves_stream_take_step_with_limited_speed(sensapex_sdk) -> None:
    m = _manip(um_per_tick=2.0)
    m.move_relative(np.array([10.0, -5.0, np.nan]), speed_um_s=9999.0)
    kind, distance, speed, accel = sensapex_sdk[1].commands("take_step")[-1]
    assert distance == [20.0, -10.0, 0.0, 0.0]  # ticks -> um
    assert 1497.0 <= speed <= 1500.0 and accel == 8000  # the SDK splits the speed over the axes (whole um/s)
    assert not sensapex_sdk[1].commands("goto_pos")  # streaming never blocks on goto_pos
    m.close()


def test_reads_come_from_the_cache(sensapex_sdk) -> None:
    m = _manip()
    for _ in range(5):
        m.read()
    cache_reads = [c for c in sensapex_sdk[1].commands("get_pos") if c[1] == 0]
    assert len(cache_reads) >= 5
    m.close()


def test_commands_never_leave_the_workspace(sensapex_sdk) -> None:
    m = _manip()
    m.move_relative(np.array([50000.0, 0.0, 0.0]), 1000.0)
    _, distance, _, _ = sensapex_sdk[1].commands("take_step")[-1]
    assert distance[0] == pytest.approx(19000.0 - 10000.0)
    m.move_absolute(np.array([-5.0, 25000.0, np.nan]), 1000.0)
    _, target, speed, _ = sensapex_sdk[1].commands("goto_pos")[-1]
    assert target[:2] == [1000.0, 19000.0] and np.isnan(target[2]) and speed <= 1000.0
    m.close()


def test_absolute_moves_work_on_a_four_axis_ump(tmp_path) -> None:
    from tests.stubs import UmpStand

    stand = UmpStand({1: (10000.0, 10000.0, 5000.0)}, axes=4)  # goto_pos wants one value per axis
    try:
        m = _manip()
        m.move_absolute(np.array([12000.0, 8000.0, np.nan]), 500.0)
        _, target, _, _ = stand.devices[1].commands("goto_pos")[-1]
        assert target[:2] == [12000.0, 8000.0] and np.isnan(target[2]) and np.isnan(target[3])
        np.testing.assert_allclose(m.read().position_ticks, [12000.0, 8000.0, 5000.0])
        m.close()
    finally:
        stand.close()


def test_missing_device_and_disconnect_are_reported(sensapex_sdk) -> None:
    with pytest.raises(DeviceLostError, match=r"device 7 not found \(devices seen: 1, 2\)"):
        SensapexManipulator("x", open_ump("169.254.255.255", 0), ManipulatorConfig(device_id=7), 1.0)
    m = _manip()
    sensapex_sdk[1].lost = True
    with pytest.raises(DeviceLostError, match="lost"):
        m.read()
    with pytest.raises(DeviceLostError):  # stays lost
        m.move_relative(np.ones(3), 100.0)
    m.close()


def test_watchdog_notices_a_silent_disconnect(sensapex_sdk) -> None:
    import time

    m = SensapexManipulator("left", open_ump("169.254.255.255", 0), CFG, 1.0, watchdog_s=0.02)
    sensapex_sdk[1].lost = True
    deadline = time.monotonic() + 5.0
    while m._lost is None and time.monotonic() < deadline:  # the watchdog polls every 20 ms
        time.sleep(0.01)
    sensapex_sdk[1].lost = False  # even if reads would work again, the device was lost
    with pytest.raises(DeviceLostError):
        m.read()
    m.close()


def test_missing_sdk_says_what_to_install(monkeypatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "sensapex", None)
    with pytest.raises(HardwareSDKMissing, match=r"pip install 'magvla\[hardware\]'"):
        import_sensapex()


def test_no_devices_at_all_is_what_the_real_sdk_says(tmp_path) -> None:
    from tests.stubs import UmpStand

    stand = UmpStand({})  # the SDK finds nothing and reads time out, as without a rig
    try:
        with pytest.raises(DeviceLostError, match=r"device 1 not found \(devices seen: none\)"):
            _manip()
        import sensapex

        with pytest.raises(sensapex.UMError, match="Timeout"):
            sensapex.UMP.get_ump().get_pos(1, timeout=0)
    finally:
        stand.close()
