"""The path from acquisition to disk: a single writer, inline or on its own thread behind a bounded queue.

Acquisition never blocks on the disk in threaded mode: a full queue drops the FRAME (counted, never silent) while
the small state messages always go through. In inline mode (the faster-than-real-time simulator) everything is
written in order on the caller's thread, which makes the files deterministic.

Every gap in time is on the record: the sink watches the host clock of everything it is handed (every stream), and
when nothing at all arrived for more than ``STALL_S`` (a stopped or starved recorder, a hung USB read), it writes
a ``stall`` event with the gap's length and counts it (``stalls``), whatever the camera's sequence numbers say.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Any

import numpy as np

from magvla_data.contract import ARMS, STALL_S
from magvla_data.jpeg import RECORD_QUALITY, encode_jpeg
from magvla_data.record.writer import EpisodeWriter
from magvla_data.rig.interfaces import CameraFrame
from magvla_data.rig.teleop import ArmCommand

_STOP = object()


class RecordSink:
    """Serialises every write to one ``EpisodeWriter``.

    Args:
        writer: The episode file.
        threaded: Write on a background thread (real time) instead of the caller's (simulated time).
        jpeg_quality: JPEG quality of the microscope frames.
        max_queued_frames: Frames that may wait for the writer before new ones are dropped (threaded mode).
    """

    def __init__(
        self, writer: EpisodeWriter, threaded: bool, jpeg_quality: int = RECORD_QUALITY, max_queued_frames: int = 60
    ) -> None:
        self.writer = writer
        self.threaded = threaded
        self.jpeg_quality = jpeg_quality
        self.dropped_frames = 0
        self.error: BaseException | None = None
        self.frame_lag_s: list[float] = []  # time from hand-over to fsync-able write, per frame
        self.stalls = 0  # gaps of more than STALL_S in every stream at once
        self._last_host_ns: int | None = None
        self._watch_lock = threading.Lock()
        self._frames_waiting = threading.BoundedSemaphore(max_queued_frames)
        self._queue: queue.Queue[Any] = queue.Queue()
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name="magvla-writer", daemon=True)
            self._thread.start()

    # -- producer side ---------------------------------------------------------------------------------------
    def frame(self, frame: CameraFrame) -> None:
        self.raise_if_failed()
        self._watch(frame.host_ns)
        if not self.threaded:
            self._write_frame(frame, time.monotonic())
            return
        if not self._frames_waiting.acquire(blocking=False):
            self.dropped_frames += 1
            return
        self._queue.put(("frame", frame, time.monotonic()))

    def json(self, topic: str, payload: dict[str, Any], seq: int = 0, device_time_s: float | None = None) -> None:
        self.raise_if_failed()
        host_ns = payload.get("host_ns")
        if isinstance(host_ns, int):
            self._watch(host_ns)
        self._json(topic, payload, seq, device_time_s)

    def _json(self, topic: str, payload: dict[str, Any], seq: int = 0, device_time_s: float | None = None) -> None:
        if self.threaded:
            self._queue.put(("json", topic, payload, seq, device_time_s))
        else:
            self.writer.write_json(topic, payload, seq, device_time_s)

    def event(self, host_ns: int, kind: str, **detail: Any) -> None:
        self.json("/events", {"host_ns": host_ns, "kind": kind, "detail": detail})

    def _watch(self, host_ns: int) -> None:
        """Note ``host_ns``; a jump past the latest time seen by more than STALL_S is a stall, recorded at once."""
        with self._watch_lock:
            last = self._last_host_ns
            if last is not None and host_ns <= last:
                return
            self._last_host_ns = host_ns
            if last is None or host_ns - last <= STALL_S * 1e9:
                return
            self.stalls += 1
        gap_s = (host_ns - last) / 1e9
        detail = {"duration_s": round(gap_s, 3), "from_host_ns": last, "to_host_ns": host_ns}
        self._json("/events", {"host_ns": last, "kind": "stall", "detail": detail})

    @property
    def last_host_ns(self) -> int | None:
        """The latest host time of anything handed to the sink."""
        return self._last_host_ns

    def raise_if_failed(self) -> None:
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Drain the queue and stop the writer thread (the caller then closes the writer)."""
        if self._thread is not None:
            self._queue.put(_STOP)
            self._thread.join()
            self._thread = None
        self.raise_if_failed()

    # -- writer side -----------------------------------------------------------------------------------------
    def _write_frame(self, frame: CameraFrame, handed_over: float) -> None:
        jpeg = encode_jpeg(frame.image, self.jpeg_quality)
        self.writer.write_frame(frame, jpeg)
        self.frame_lag_s.append(time.monotonic() - handed_over)

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            if self.error is not None:  # keep draining so producers never block
                if item[0] == "frame":
                    self._frames_waiting.release()
                continue
            try:
                if item[0] == "frame":
                    try:
                        self._write_frame(item[1], item[2])
                    finally:
                        self._frames_waiting.release()
                else:
                    self.writer.write_json(item[1], item[2], item[3], item[4])
            except BaseException as exc:  # noqa: BLE001 - handed to the producer thread
                self.error = exc


def lag_stats_ms(lags_s: list[float]) -> dict[str, float]:
    if not lags_s:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    arr = np.asarray(lags_s) * 1e3
    return {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99)), "max": float(arr.max())}


# -- payloads of the state streams (shared by the simulated and the hardware recorder) --------------------------
def haptic_payload(sample: Any, host_ns: int) -> dict[str, Any]:
    return {
        "host_ns": host_ns,
        "seq": sample.seq,
        "device_time_s": sample.device_time_s,
        "position_mm": [float(v) for v in sample.position_mm],
        "buttons": int(sample.buttons),
    }


def manipulator_payload(state: Any, host_ns: int) -> dict[str, Any]:
    return {
        "host_ns": host_ns,
        "seq": state.seq,
        "device_time_s": state.device_time_s,
        "position_ticks": [float(v) for v in state.position_ticks],
        "busy": bool(state.busy),
    }


def command_payload(command: Any, host_ns: int) -> dict[str, Any]:
    return {
        "host_ns": host_ns,
        "target_ticks": [float(v) for v in command.target_ticks],
        "delta_ticks": [float(v) for v in command.delta_ticks],
        "engaged": bool(command.engaged),
    }


def policy_command_messages(
    state_ticks: np.ndarray, targets_ticks: np.ndarray, host_ns: int, arms: tuple[int, ...] = (0, 1)
) -> list[tuple[str, dict[str, Any]]]:
    """``/command/<arm>`` messages of commands that did not come from a haptic device (a policy's): the state
    (4,) ticks and one target (2,) ticks per arm in ``arms``, engaged, with the delta from the state."""
    out = []
    for j, arm in enumerate(arms):
        target = np.asarray(targets_ticks[j], dtype=float)
        delta = target - np.asarray(state_ticks[2 * arm : 2 * arm + 2], dtype=float)
        out.append((f"/command/{ARMS[arm]}", command_payload(ArmCommand(target, delta, engaged=True), host_ns)))
    return out


def force_payload(force_n: Any, engaged: bool, wall_mm: Any, host_ns: int) -> dict[str, Any]:
    return {
        "host_ns": host_ns,
        "force_n": [float(v) for v in force_n],
        "engaged": bool(engaged),
        "wall_mm": [float(v) for v in wall_mm],
    }
