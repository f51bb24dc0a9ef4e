"""``magvla rig check`` over the SDK stand-ins: rates and positions, nothing moves without --jog, one line per
missing device."""

import dataclasses
import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from cli.main import app
from magvla_data.rig.check import check_rig
from magvla_data.rig.config import load_rig_config

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"
runner = CliRunner()


def _config():
    return dataclasses.replace(load_rig_config(EXAMPLE), haptic_timeout_s=2.0)


def test_every_device_is_read_and_nothing_moves(sensapex_sdk, openhaptics_sdk, fake_camera) -> None:
    openhaptics_sdk.set("Left Touch", [1.0, 2.0, 3.0], 1)
    report = check_rig(_config(), seconds=0.6)
    assert report.ok, [(d.name, d.error) for d in report.devices]
    by = {d.name: d for d in report.devices}
    assert list(by) == ["left_manipulator", "right_manipulator", "camera", "left_touch (Left Touch)",
                        "right_touch (Right Touch)"]  # fmt: skip
    left = by["left_touch (Left Touch)"].stats
    assert left["rate_hz"] > 50 and left["position_mm"] == [1.0, 2.0, 3.0] and left["buttons_seen"] == [1]
    manip = by["left_manipulator"].stats
    assert manip["read"]["rate_hz"] > 20 and manip["position_ticks"] == [10000.0, 10000.0, 5000.0]
    cam = by["camera"].stats
    assert 20 < cam["rate_hz"] < 40 and cam["frame_shape"] == [960, 1280, 3] and cam["dropped_frames"] == 0
    assert abs(cam["device_minus_host_ms"]) < 20  # both on CLOCK_MONOTONIC
    for dev in (1, 2):
        assert not sensapex_sdk[dev].commands("take_step") and not sensapex_sdk[dev].commands("goto_pos")
        assert not sensapex_sdk[dev].commands("stop")


def test_jog_moves_each_confirmed_arm_within_its_limits_and_back(sensapex_sdk, openhaptics_sdk, fake_camera) -> None:
    asked = []
    report = check_rig(_config(), seconds=0.3, jog=lambda arm: asked.append(arm) or arm == "left")
    assert asked == ["left", "right"]
    steps = sensapex_sdk[1].commands("take_step")
    assert len(steps) == 2 and steps[0][1][0] == 50.0 and steps[1][1][0] == -50.0 and steps[0][2] <= 100.0
    assert not sensapex_sdk[2].commands("take_step")  # the right arm was not confirmed
    jog = next(d for d in report.devices if d.name == "left_manipulator").stats["jog"]
    assert jog["moved_ticks"][0] == 50.0 and jog["returned_within_ticks"] == 0.0
    np.testing.assert_allclose(sensapex_sdk[1].pos_um[:3], [10000.0, 10000.0, 5000.0])


def test_missing_devices_are_one_line_each_with_exit_2(sensapex_sdk, openhaptics_sdk, fake_camera, tmp_path) -> None:
    sensapex_sdk[2].lost = True  # not on the network
    text = EXAMPLE.read_text().replace("{name: Right Touch}", "{name: Other Touch}").replace("source: 0", "source: 7")
    (tmp_path / "rig.yaml").write_text(text)
    result = runner.invoke(app, ["rig", "check", "--config", str(tmp_path / "rig.yaml"), "--seconds", "0.3"])
    assert result.exit_code == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 4, lines
    assert lines[0].endswith("rig.yaml: right_manipulator: Sensapex device 2 not found (devices seen: 1)")
    assert "rig.yaml: camera 7 could not be opened" in lines[1]
    assert "'Other Touch' could not be opened" in lines[2] and "'Other Touch' could not be opened" in lines[3]
    assert all(line.startswith(f"magvla: error: {tmp_path / 'rig.yaml'}: ") for line in lines)


def test_the_cli_reports_as_json(sensapex_sdk, openhaptics_sdk, fake_camera) -> None:
    result = runner.invoke(app, ["rig", "check", "--config", str(EXAMPLE), "--seconds", "0.3", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["ok"] and len(report["devices"]) == 5 and isinstance(report["wall_minus_master_ns"], int)


def test_a_rig_with_no_device_reachable_is_reported_without_waiting_out_the_seconds(
    sensapex_sdk, openhaptics_sdk, fake_camera
) -> None:
    import time

    for dev in (1, 2):
        sensapex_sdk[dev].lost = True
    config = dataclasses.replace(
        _config(),
        camera=dataclasses.replace(_config().camera, source=7),
        haptics=tuple(dataclasses.replace(h, name=f"Other Touch {i}") for i, h in enumerate(_config().haptics)),
    )
    started = time.monotonic()
    report = check_rig(config, seconds=60.0)  # nothing to read: it must not sit out the minute
    assert time.monotonic() - started < 30.0
    assert not report.ok and all(not d.ok and d.error for d in report.devices) and len(report.devices) == 5
