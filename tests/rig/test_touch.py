import time

import numpy as np
import pytest

from magvla_data.rig.interfaces import DeviceLostError
from magvla_data.rig.sensapex_uMp import HardwareSDKMissing
from magvla_data.rig.touch import TouchPair, import_openhaptics


def _wait_for_samples(pair: TouchPair) -> None:
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        try:
            pair.devices[0].read()
            pair.devices[1].read()
            return
        except DeviceLostError:
            time.sleep(0.005)
    raise AssertionError("no haptic samples")


def test_two_named_devices_one_scheduler_per_device_frames(openhaptics_sdk) -> None:
    openhaptics_sdk.set("Left Touch", [1.0, 2.0, 3.0], 1)
    openhaptics_sdk.set("Right Touch", [-4.0, 5.0, -6.0], 3)
    pair = TouchPair(("Left Touch", "Right Touch"), stale_s=2.0)  # a loaded CI machine may starve the fake's thread
    _wait_for_samples(pair)
    left, right = pair.devices[0].read(), pair.devices[1].read()
    np.testing.assert_allclose(left.position_mm, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(right.position_mm, [-4.0, 5.0, -6.0])
    assert (left.buttons, right.buttons) == (1, 3)
    # each device gets its own frame in the one callback, made current first (the stand-in reads the current one)
    assert openhaptics_sdk.frames("Left Touch") > 0 and openhaptics_sdk.frames("Right Touch") > 0
    pair.devices[0].drain()
    openhaptics_sdk.wait_frames(8)
    samples = pair.devices[0].drain()
    assert len(samples) > 5 and all(b.seq == a.seq + 1 for a, b in zip(samples, samples[1:], strict=False))
    pair.close()


def test_unknown_device_name_is_a_clear_error(openhaptics_sdk) -> None:
    with pytest.raises(DeviceLostError, match="'Middle Touch' could not be opened"):
        TouchPair(("Left Touch", "Middle Touch"))


def test_error_in_the_servo_loop_means_device_lost(openhaptics_sdk) -> None:
    pair = TouchPair(("Left Touch", "Right Touch"), stale_s=2.0)
    _wait_for_samples(pair)
    openhaptics_sdk.fail("Right Touch")  # its frames now fail with HD_COMM_ERROR
    deadline = time.monotonic() + 2.0
    while pair._failure is None and time.monotonic() < deadline:  # the servo thread's next callback
        time.sleep(0.005)
    with pytest.raises(DeviceLostError, match="servo loop failed: RuntimeError: OpenHaptics error 0x0302"):
        pair.devices[1].read()
    pair.close()


def test_stale_samples_mean_device_lost(openhaptics_sdk) -> None:
    pair = TouchPair(("Left Touch", "Right Touch"), stale_s=0.05)
    _wait_for_samples(pair)
    openhaptics_sdk.stop_scheduler()
    time.sleep(0.1)
    with pytest.raises(DeviceLostError, match="no update"):
        pair.devices[0].read()
    pair.close()


def test_missing_openhaptics_sdk_is_one_line(monkeypatch) -> None:
    import importlib

    def broken(name: str):
        raise OSError("libHD.so: cannot open shared object file: No such file or directory")

    monkeypatch.setattr(importlib, "import_module", broken)
    with pytest.raises(HardwareSDKMissing, match="OpenHaptics SDK"):
        import_openhaptics()
