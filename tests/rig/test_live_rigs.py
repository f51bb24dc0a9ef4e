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
