"""The registry of opened rigs (rig/live_rigs.py) that lets the LeRobot teleoperator find the robot's arms."""

from magvla_data.rig import live_rigs


def test_a_rig_is_found_by_name_while_registered() -> None:
    arms = (object(), object())
    assert live_rigs.lookup("bench") is None
    live_rigs.register("bench", arms)
    try:
        assert live_rigs.lookup("bench") is arms and live_rigs.lookup("other") is None
    finally:
        live_rigs.unregister("bench")
    assert live_rigs.lookup("bench") is None
    live_rigs.unregister("bench")  # twice is harmless


def test_precalibrated_fills_lerobots_abstract_calibration_hooks() -> None:
    from lerobot.robots.robot import Robot
    from lerobot.teleoperators.teleoperator import Teleoperator

    for base in (Robot, Teleoperator):
        hooks = {"is_calibrated", "calibrate", "configure"}
        assert hooks <= base.__abstractmethods__  # what LeRobot requires of every device
        mixed = type("Device", (live_rigs.Precalibrated, base), {})
        assert not hooks & mixed.__abstractmethods__
    device = live_rigs.Precalibrated()
    assert device.is_calibrated and device.calibrate() is None and device.configure() is None
