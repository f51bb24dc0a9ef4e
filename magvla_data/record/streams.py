"""What every rig publishes, in the raw episode topics (``writer.py``): one logger for the simulated rig and the lab
rig, for ``magvla record``, for a rollout's lead-in and for a takeover.

    haptic devices (drain: every sample since the last call)  -> /haptic/{left,right}
    teleop commands, or a policy's                            -> /command/{left,right}
    forces sent to the Touch devices                          -> /haptic_force/{left,right}
    new manipulator reports (once per sequence number)        -> /manipulator/{left,right}
    camera frames (CameraThread, or the simulator's frame due) -> /microscope/image
    the simulator's ground truth (simulated rigs only)        -> /sim/ground_truth
    no frame for more than STALL_S                            -> /events camera_stall (counted on the episode)

The logger only reads the device interfaces (``rig/interfaces.py``), so a simulated device and a real one log
alike. ``restamp`` stamps each message with the loop's host time rather than the device's own: simulated devices
keep the simulated clock, and a recording paced to the wall clock stamps the wall's.

``LeadInBuffer`` takes the same calls as a ``RecordSink`` and keeps only the last ``lead_in_s`` seconds, so a
rollout can record what came just before a takeover without writing every trial to disk; ``SwitchSink`` hands
the streams from one sink to another (the buffer, then the takeover's episode) between two threads.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from magvla_data.contract import ARMS, STALL_S
from magvla_data.errors import BadInput
from magvla_data.record.sink import (
    command_payload,
    force_payload,
    haptic_payload,
    manipulator_payload,
    policy_command_messages,
)
from magvla_data.rig.interfaces import CameraFrame
from magvla_data.rig.teleop import ArmCommand, TeleopTick


class StreamLogger:
    """One rig's streams into a sink (``RecordSink``, ``LeadInBuffer`` or ``SwitchSink``).

    Args:
        manipulators: Both arms (left, right).
        haptics: Both haptic devices (left, right; ``drain`` gives every sample since the last drain), or None
            (a rollout without Touch devices).
        restamp: Stamp messages with the host time the caller passes instead of each sample's ``host_ns``.
    """

    def __init__(self, manipulators: Sequence[Any], haptics: Sequence[Any] | None = None, restamp: bool = False):
        self.manipulators, self.haptic_devices, self.restamp = manipulators, haptics, restamp
        self._last_report = [-1, -1]
        self.last_frame_ns: int | None = None
        self._in_stall = False

    def _stamp(self, sample: Any, host_ns: int) -> int:
        return host_ns if self.restamp else int(sample.host_ns)

    # -- the operator's side -------------------------------------------------------------------------------------
    def haptics(self, sink: Any, host_ns: int) -> None:
        """Every haptic sample since the last call, per arm, oldest first."""
        for arm, name in enumerate(ARMS):
            for s in self.haptic_devices[arm].drain() if self.haptic_devices is not None else ():
                payload = haptic_payload(s, self._stamp(s, host_ns))
                sink.json(f"/haptic/{name}", payload, seq=s.seq, device_time_s=s.device_time_s)

    def discard_haptics(self) -> None:
        """Drop the samples since the last call (between episodes nothing is recorded)."""
        for device in self.haptic_devices or ():
            device.drain()

    def commands(self, sink: Any, commands: Sequence[ArmCommand | None], host_ns: int) -> None:
        """Each arm's command of this tick (None: that arm was not commanded)."""
        for arm, name in enumerate(ARMS):
            if commands[arm] is not None:
                sink.json(f"/command/{name}", command_payload(commands[arm], host_ns))

    def forces(self, sink: Any, forces: Sequence[tuple[np.ndarray, np.ndarray]], engaged: Sequence[bool], host_ns: int):
        """The force (3,) N sent to each Touch and how far (3,) mm its hand is past the workspace wall."""
        for arm, name in enumerate(ARMS):
            force, wall = forces[arm]
            sink.json(f"/haptic_force/{name}", force_payload(force, engaged[arm], wall, host_ns))

    def teleop(
        self, sink: Any, tick: TeleopTick, host_ns: int, forces: Sequence[tuple[np.ndarray, np.ndarray]] | None = None
    ) -> None:
        """One teleop tick: its forces (when rendered), the haptic samples since the last tick, its commands."""
        if forces is not None:
            self.forces(sink, forces, [c.engaged for c in tick.commands], host_ns)
        self.haptics(sink, host_ns)
        self.commands(sink, tick.commands, host_ns)

    # -- the policy's side ---------------------------------------------------------------------------------------
    def policy_commands(
        self, sink: Any, state_ticks: np.ndarray, targets_ticks: np.ndarray, host_ns: int, arms: Sequence[int] = (0, 1)
    ) -> None:
        """Commands that did not come from the haptic devices: state (4,) -> targets (n, 2) ticks for ``arms``."""
        for topic, payload in policy_command_messages(state_ticks, targets_ticks, host_ns, tuple(arms)):
            sink.json(topic, payload)

    # -- the rig's state -----------------------------------------------------------------------------------------
    def reports(self, sink: Any, host_ns: int) -> None:
        """Each arm's report when it is new (its sequence number changed)."""
        for arm, name in enumerate(ARMS):
            report = self.manipulators[arm].read()
            if report.seq != self._last_report[arm]:
                self._last_report[arm] = report.seq
                payload = manipulator_payload(report, self._stamp(report, host_ns))
                sink.json(f"/manipulator/{name}", payload, seq=report.seq, device_time_s=report.device_time_s)

    def resend_reports(self) -> None:
        """Publish both arms' current reports again at the next ``reports`` (a new file starts with them)."""
        self._last_report = [-1, -1]

    def frame(self, sink: Any, frame: CameraFrame) -> None:
        self.last_frame_ns = frame.host_ns
        sink.frame(frame)

    def camera_stalled(self, sink: Any, host_ns: int) -> bool:
        """Whether a camera stall starts at ``host_ns`` (no frame for more than STALL_S; recorded as an event)."""
        if self.last_frame_ns is None:
            self.last_frame_ns = host_ns
        stalled = host_ns - self.last_frame_ns > STALL_S * 1e9
        starts = stalled and not self._in_stall
        if starts:
            sink.event(host_ns, "camera_stall", since_ns=self.last_frame_ns)
        self._in_stall = stalled
        return starts


def ground_truth(sink: Any, rig: Any, host_ns: int) -> None:
    """The simulator's state after a physics step (``/sim/ground_truth``): robot, cargo, magnets, contact, phase."""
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


class SwitchSink:
    """The sink the streams go to now (``target``), shared by the camera thread and the control loop: switching
    it (``switch``) and every write hold one lock, so no message goes to a sink that was just closed."""

    def __init__(self, target: Any) -> None:
        self.lock = threading.Lock()
        self.target = target

    def switch(self, target: Any) -> Any:
        """Send everything to ``target`` from now on; returns the previous target."""
        with self.lock:
            previous, self.target = self.target, target
        return previous

    def json(self, topic: str, payload: dict[str, Any], seq: int = 0, device_time_s: float | None = None) -> None:
        with self.lock:
            self.target.json(topic, payload, seq=seq, device_time_s=device_time_s)

    def frame(self, frame: CameraFrame) -> None:
        with self.lock:
            self.target.frame(frame)

    def event(self, host_ns: int, kind: str, **detail: Any) -> None:
        with self.lock:
            self.target.event(host_ns, kind, **detail)
