"""What a simulated rig publishes after each physics step, in the raw episode topics (writer.py).

Shared by ``magvla record --backend sim`` and by rollouts that record corrections:

    teleop tick (control ticks)  -> /haptic/{left,right}, /command/{left,right}, /haptic_force/{left,right}
    new manipulator report       -> /manipulator/{left,right}
    every physics step           -> /sim/ground_truth
    frame due (30 Hz)            -> /microscope/image

``LeadInBuffer`` takes the same calls as a ``RecordSink`` and keeps only the last ``lead_in_s`` seconds, so a
rollout can record what came just before a takeover without writing every trial to disk.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from magvla_data.contract import ARMS
from magvla_data.errors import BadInput
from magvla_data.record.sink import (
    command_payload,
    force_payload,
    haptic_payload,
    manipulator_payload,
    policy_command_messages,
)
from magvla_data.rig.interfaces import CameraFrame
from magvla_data.teleop import TeleopTick

ForceCue = Callable[[int, np.ndarray, bool], tuple[np.ndarray, np.ndarray]]  # (arm, hand_mm, engaged) -> force, wall


class SimStreams:
    """Publishes one ``SimRig``'s streams to a sink (``RecordSink`` or ``LeadInBuffer``)."""

    def __init__(self, rig: Any) -> None:
        self.rig = rig
        self._last_report = [-1, -1]

    def teleop(self, sink: Any, tick: TeleopTick, host_ns: int, force_cue: ForceCue | None = None) -> None:
        """The haptic samples and the commands of one teleop tick (and the Touch's force, given ``force_cue``)."""
        for arm, name in enumerate(ARMS):
            h, command = tick.haptic[arm], tick.commands[arm]
            sink.json(f"/haptic/{name}", haptic_payload(h, host_ns), seq=h.seq, device_time_s=h.device_time_s)
            sink.json(f"/command/{name}", command_payload(command, host_ns))
            if force_cue is not None:
                force, wall = force_cue(arm, h.position_mm, command.engaged)
                sink.json(f"/haptic_force/{name}", force_payload(force, command.engaged, wall, host_ns))

    def commands(self, sink: Any, state_ticks: np.ndarray, targets_ticks: np.ndarray, host_ns: int) -> None:
        """Commands that did not come from the haptic devices (a policy's): state (4,) -> targets (2, 2) ticks."""
        for topic, payload in policy_command_messages(state_ticks, targets_ticks, host_ns):
            sink.json(topic, payload)

    def state(self, sink: Any, host_ns: int) -> None:
        """New manipulator reports and the ground truth, after a physics step."""
        rig = self.rig
        for arm, name in enumerate(ARMS):
            report = rig.manipulators[arm].read()
            if report.seq != self._last_report[arm]:
                self._last_report[arm] = report.seq
                sink.json(
                    f"/manipulator/{name}",
                    manipulator_payload(report, host_ns),
                    seq=report.seq,
                    device_time_s=report.device_time_s,
                )
        world, gt = rig.world, rig.ground_truth
        sink.json(
            "/sim/ground_truth",
            {
                "host_ns": host_ns,
                "robot_xy_um": [world.robot.position.x, world.robot.position.y],
                "robot_angle_rad": float(world.robot.angle),
                "cargo_xy_um": [world.cargo.position.x, world.cargo.position.y],
                "magnets_xy_um": rig.magnets_xy_um().tolist(),
                "contact": gt.contact,
                "phase": gt.phase,
            },
            device_time_s=rig.t_s,
        )

    def resend_reports(self) -> None:
        """Publish both arms' current reports again at the next ``state`` (a new file starts with them)."""
        self._last_report = [-1, -1]


class LeadInBuffer:
    """A sink that keeps the last ``lead_in_s`` seconds of messages and frames (host time), in order.

    ``replay(sink)`` hands them to a real sink. Frames are kept as captured (encoded only when replayed).
    """

    def __init__(self, lead_in_s: float) -> None:
        if not lead_in_s >= 0:
            raise BadInput(f"lead-in must be >= 0 s, got {lead_in_s!r}")
        self.lead_in_ns = round(lead_in_s * 1e9)
        self._items: deque[tuple[int, str, tuple[Any, ...]]] = deque()

    def _add(self, host_ns: int, kind: str, args: tuple[Any, ...]) -> None:
        self._items.append((host_ns, kind, args))
        while self._items and self._items[0][0] < host_ns - self.lead_in_ns:
            self._items.popleft()

    def json(self, topic: str, payload: dict[str, Any], seq: int = 0, device_time_s: float | None = None) -> None:
        self._add(int(payload["host_ns"]), "json", (topic, payload, seq, device_time_s))

    def frame(self, frame: CameraFrame) -> None:
        self._add(frame.host_ns, "frame", (frame,))

    def event(self, host_ns: int, kind: str, **detail: Any) -> None:
        self.json("/events", {"host_ns": host_ns, "kind": kind, "detail": detail})

    @property
    def start_ns(self) -> int | None:
        """Host time of the oldest item kept."""
        return self._items[0][0] if self._items else None

    def replay(self, sink: Any) -> None:
        """Everything kept, oldest first, into ``sink``; the buffer is emptied.

        Frames older than the first report of either arm are left out (a frame needs both arms' states).
        """
        first_report = [
            next((t for t, k, a in self._items if k == "json" and a[0] == f"/manipulator/{arm}"), None) for arm in ARMS
        ]
        states_from = max((t for t in first_report if t is not None), default=0)
        while self._items:
            host_ns, kind, args = self._items.popleft()
            if kind == "frame":
                if host_ns >= states_from:
                    sink.frame(*args)
            else:
                sink.json(*args)
