"""The rigs' streams (record/streams.py) and the lead-in buffer that holds the last seconds of them."""

import numpy as np
import pytest

from magvla_data.record.streams import LeadInBuffer, StreamLogger, ground_truth
from magvla_data.rig.interfaces import CameraFrame
from magvla_data.sim.rig import SimRig, SimRigConfig


class Calls:
    """A sink that keeps what it is handed, in order."""

    def __init__(self) -> None:
        self.items: list[tuple] = []

    def json(self, topic, payload, seq=0, device_time_s=None) -> None:
        self.items.append(("json", topic, payload["host_ns"]))

    def frame(self, frame) -> None:
        self.items.append(("frame", frame.host_ns))


def _frame(host_ns: int) -> CameraFrame:
    return CameraFrame(host_ns, host_ns, np.zeros((2, 2, 3), np.uint8))


def _report(buffer: LeadInBuffer, arm: str, host_ns: int) -> None:
    buffer.json(f"/manipulator/{arm}", {"host_ns": host_ns})


def test_the_buffer_keeps_only_the_last_seconds_in_order() -> None:
    buffer = LeadInBuffer(0.5)
    for k in range(20):  # 2 s at 10 Hz of frames and reports
        t = k * 100_000_000
        _report(buffer, "left", t)
        _report(buffer, "right", t)
        buffer.frame(_frame(t + 1))
    assert buffer.start_ns == 1_400_000_001  # the newest item (1.9 s + 1 ns) - 0.5 s
    sink = Calls()
    buffer.replay(sink)
    assert [i[-1] for i in sink.items] == sorted(i[-1] for i in sink.items)  # oldest first
    # the frame at 1.4 s + 1 ns is kept but has no arm state before it (the reports at 1.4 s fell out): left out
    assert {i[-1] for i in sink.items if i[0] == "frame"} == {t * 100_000_000 + 1 for t in range(15, 20)}
    assert buffer.start_ns is None  # emptied


def test_frames_before_both_arms_have_a_state_are_left_out() -> None:
    buffer = LeadInBuffer(10.0)
    buffer.frame(_frame(1))
    _report(buffer, "left", 2)
    buffer.frame(_frame(3))  # the right arm has no state yet
    _report(buffer, "right", 4)
    buffer.frame(_frame(5))
    sink = Calls()
    buffer.replay(sink)
    assert [i for i in sink.items if i[0] == "frame"] == [("frame", 5)]


def test_a_negative_lead_in_is_refused() -> None:
    with pytest.raises(ValueError, match="lead-in must be >= 0 s"):
        LeadInBuffer(-1.0)


def test_the_rig_publishes_its_state_reports_once_and_ground_truth_every_step() -> None:
    rig = SimRig(SimRigConfig(task="A", seed=3))
    streams, sink = StreamLogger(rig.manipulators, rig.haptics, restamp=True), Calls()
    for _ in range(60):
        rig.step()
        streams.reports(sink, rig.clock.now_ns)
        ground_truth(sink, rig, rig.clock.now_ns)
    topics = [i[1] for i in sink.items]
    assert topics.count("/sim/ground_truth") == 60
    left = [i[2] for i in sink.items if i[1] == "/manipulator/left"]
    assert left and len(left) == len(set(left)) and len(left) < 60  # each new report once, at the report rate


def test_a_policys_commands_are_recorded_as_engaged_moves_from_the_state() -> None:
    from magvla_data.record.sink import policy_command_messages

    state = np.array([100.0, 200.0, 300.0, 400.0])
    both = policy_command_messages(state, np.array([[110.0, 190.0], [300.0, 430.0]]), 7)
    assert [t for t, _ in both] == ["/command/left", "/command/right"]
    assert both[0][1]["delta_ticks"] == [10.0, -10.0] and both[1][1]["target_ticks"] == [300.0, 430.0]
    assert all(p["engaged"] and p["host_ns"] == 7 for _, p in both)
    right = policy_command_messages(state, np.array([[305.0, 400.0]]), 8, arms=(1,))  # the other arm is held
    assert [t for t, _ in right] == ["/command/right"] and right[0][1]["delta_ticks"] == [5.0, 0.0]
