"""The rig as one object (rig/hardware.py) over the real SDK packages on their C stand-ins and the camera fake."""

import dataclasses
from pathlib import Path

import pytest

from magvla_data.rig.config import load_rig_config
from magvla_data.rig.hardware import HardwareRig

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"


def _config():
    return dataclasses.replace(load_rig_config(EXAMPLE), haptic_timeout_s=2.0)


def test_record_opens_every_device_and_close_releases_them(sensapex_sdk, openhaptics_sdk, fake_camera) -> None:
    rig = HardwareRig(_config())
    assert len(rig.manipulators) == 2 and rig.teleop is not None
    assert openhaptics_sdk.is_open("Left Touch") and openhaptics_sdk.is_open("Right Touch")
    assert [round(float(v)) for v in rig.mappings[0].command_ticks] == [10000, 10000]  # starts where the arm is
    rig.close()
    assert not openhaptics_sdk.is_open("Left Touch") and not fake_camera.instances[-1].opened
    for dev in (1, 2):
        assert sensapex_sdk[dev].commands("stop")  # both arms stopped on close


def test_a_rollout_without_corrections_opens_no_touch(sensapex_sdk, openhaptics_sdk, fake_camera) -> None:
    rig = HardwareRig(_config(), haptics=False)
    assert rig.touch is None and rig.teleop is None
    assert not openhaptics_sdk.is_open("Left Touch") and not openhaptics_sdk.is_open("Right Touch")
    with pytest.raises(RuntimeError, match="opened without its Touch devices"):
        _ = rig.haptics
    rig.zero_forces()  # nothing to zero: no error
    rig.close()
    for dev in (1, 2):
        assert sensapex_sdk[dev].commands("stop")
    assert not fake_camera.instances[-1].opened
