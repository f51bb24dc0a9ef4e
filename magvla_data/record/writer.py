"""Raw episode files: one self-describing, append-only, chunked MCAP file per episode.

Foxglove Studio opens the files as they are (the microscope stream uses Foxglove's own CompressedImage schema; the
other streams are JSON with JSON schemas embedded in the file). ``tests/record/test_writer.py`` parses the tables
below and checks every recorded file against them.

File: ``<RAW>/episode_<NNNNNN>.mcap``, MCAP profile ``magvla-raw``, zstd chunks of at most 512 KiB.
Crash safety: every 0.5 s (wall clock or episode time, whichever comes first; every 0.2 s for a recorder on the wall
clock: the lab rig, a realtime simulation) the open chunk is closed and written, so a kill loses at most the last
0.5 s (0.2 s plus what waited in the writer's queue, on the wall clock), and an fsync is asked of a thread of its
own (``_Fsyncer``: a slow fsync on a busy disk never holds back the next chunk's write); ``magvla recover``
rebuilds the index of an unfinished file.

Time: the master clock is the host receive time (``time.monotonic_ns()`` on hardware, the simulated clock in the
simulator); JSON messages carry it as ``host_ns`` (with ``device_time_s`` and ``seq``). ``log_time`` is that time
moved onto the wall clock (master + ``clock_offsets.wall_minus_master_ns``, format 2), so Foxglove and ``mcap`` show
real dates; format 1 files had the master clock itself there (the reader still reads them).
``publish_time`` is the device's own time in ns where the device has one (else host time), ``sequence`` the
device's sample counter.

Metadata values are plain strings for the text fields (``STRING_KEYS``: ``task: A``; a None reason is left out) and
JSON for the others (numbers, objects, ``null``); format 1 stored every value as JSON (the reader reads both).

TOPICS
    topic                 schema                     encoding    fields
    /microscope/image     foxglove.CompressedImage   protobuf    timestamp frame_id data format
    /haptic/left          magvla.HapticSample        jsonschema  host_ns seq device_time_s position_mm buttons
    /haptic/right         magvla.HapticSample        jsonschema  host_ns seq device_time_s position_mm buttons
    /haptic_force/left    magvla.HapticForce         jsonschema  host_ns force_n engaged wall_mm
    /haptic_force/right   magvla.HapticForce         jsonschema  host_ns force_n engaged wall_mm
    /manipulator/left     magvla.ManipulatorState    jsonschema  host_ns seq device_time_s position_ticks busy
    /manipulator/right    magvla.ManipulatorState    jsonschema  host_ns seq device_time_s position_ticks busy
    /command/left         magvla.ArmCommand          jsonschema  host_ns target_ticks delta_ticks engaged
    /command/right        magvla.ArmCommand          jsonschema  host_ns target_ticks delta_ticks engaged
    /events               magvla.Event               jsonschema  host_ns kind detail
    /sim/ground_truth     magvla.SimGroundTruth      jsonschema  host_ns robot_xy_um robot_angle_rad cargo_xy_um magnets_xy_um contact phase

METADATA
    name                  keys
    magvla.episode        format_version episode_index task operator seed backend software_version position_unit um_per_tick rig_config clock_offsets start_host_ns
    magvla.episode_end    status reason end_host_ns frames dropped_frames camera_stalls stalls summary

Units: positions of the haptic devices in mm, of the manipulators in ticks (``um_per_tick`` µm each), of the
simulated bodies in µm in the phantom's image frame (x right, y down); angles in radians; ``phase`` 0 approach,
1 transport. ``/haptic_force/*`` is the force commanded to each Touch at every control tick (N, in the Touch's
frame; ``wall_mm`` how far the hand is past the workspace wall; zero where force feedback is off).
``/sim/ground_truth`` exists only for simulated sessions. ``status`` is ``complete`` or ``aborted``
(``reason`` says why); ``clock_offsets`` holds ``wall_minus_master_ns`` (time.time_ns() - master clock) at start.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import threading
import time
from pathlib import Path
from typing import Any

from foxglove.messages import CompressedImage, Timestamp
from mcap.writer import CompressionType, Writer

from magvla_data.jpeg import encode_jpeg
from magvla_data.rig.interfaces import CameraFrame

PROFILE = "magvla-raw"
FORMAT_VERSION = 2
IMAGE_TOPIC = "/microscope/image"
FLUSH_INTERVAL_S = 0.5
REALTIME_FLUSH_INTERVAL_S = 0.2  # a kill on the rig costs at most the last ~0.25 s of an episode
CHUNK_SIZE = 512 * 1024

_NUM = {"type": "number"}
_VEC = {"type": "array", "items": _NUM, "minItems": 2}  # x, y first (readers take [:2])
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    "magvla.HapticSample": {
        "host_ns": {"type": "integer"},
        "seq": {"type": "integer"},
        "device_time_s": {"type": ["number", "null"]},
        "position_mm": _VEC3,
        "buttons": {"type": "integer"},
    },
    "magvla.ManipulatorState": {
        "host_ns": {"type": "integer"},
        "seq": {"type": "integer"},
        "device_time_s": {"type": ["number", "null"]},
        "position_ticks": _VEC,
        "busy": {"type": "boolean"},
    },
    "magvla.ArmCommand": {
        "host_ns": {"type": "integer"},
        "target_ticks": _VEC,
        "delta_ticks": _VEC,
        "engaged": {"type": "boolean"},
    },
    "magvla.HapticForce": {
        "host_ns": {"type": "integer"},
        "force_n": _VEC,
        "engaged": {"type": "boolean"},
        "wall_mm": _VEC,
    },
    "magvla.Event": {"host_ns": {"type": "integer"}, "kind": {"type": "string"}, "detail": {"type": "object"}},
    "magvla.SimGroundTruth": {
        "host_ns": {"type": "integer"},
        "robot_xy_um": _VEC,
        "robot_angle_rad": _NUM,
        "cargo_xy_um": _VEC,
        "magnets_xy_um": {"type": "array", "items": _VEC},
        "contact": {"type": "boolean"},
        "phase": {"type": "integer"},
    },
}
TOPIC_SCHEMAS: dict[str, str] = {
    "/haptic/left": "magvla.HapticSample",
    "/haptic/right": "magvla.HapticSample",
    "/haptic_force/left": "magvla.HapticForce",
    "/haptic_force/right": "magvla.HapticForce",
    "/manipulator/left": "magvla.ManipulatorState",
    "/manipulator/right": "magvla.ManipulatorState",
    "/command/left": "magvla.ArmCommand",
    "/command/right": "magvla.ArmCommand",
    "/events": "magvla.Event",
    "/sim/ground_truth": "magvla.SimGroundTruth",
}
EPISODE_META_KEYS = [
    "format_version",
    "episode_index",
    "task",
    "operator",
    "seed",
    "backend",
    "software_version",
    "position_unit",
    "um_per_tick",
    "rig_config",
    "clock_offsets",
    "start_host_ns",
]
EPISODE_END_KEYS = [
    "status",
    "reason",
    "end_host_ns",
    "frames",
    "dropped_frames",
    "camera_stalls",
    "stalls",
    "summary",
]
STRING_KEYS = frozenset({"task", "operator", "backend", "software_version", "position_unit", "status", "reason"})


class DiskFullError(OSError):
    """The disk filled up while recording."""


def encode_metadata(values: dict[str, Any], version: int = FORMAT_VERSION) -> dict[str, str]:
    """MCAP metadata holds strings: text fields as they are (absent when None), everything else as JSON.

    Format 1 stored every value as JSON (``task: '"A"'``); ``decode_metadata`` reads both.
    """
    if version < 2:
        return {k: json.dumps(v) for k, v in values.items()}
    out = {}
    for k, v in values.items():
        if k in STRING_KEYS and (v is None or isinstance(v, str)):
            if v is not None:
                out[k] = v
        else:
            out[k] = json.dumps(v)
    return out


def decode_metadata(raw: dict[str, str], version: int | None = None) -> dict[str, Any]:
    """The values ``encode_metadata`` stored; ``version`` None reads it from ``raw`` (an episode record).

    Raises ValueError when a JSON value does not parse.
    """
    if version is None:
        version = int(json.loads(raw.get("format_version", "1")))
    if version < 2:
        return {k: json.loads(v) for k, v in raw.items()}
    known = set(EPISODE_META_KEYS) | set(EPISODE_END_KEYS)
    out: dict[str, Any] = {}
    for k, v in raw.items():
        if k in STRING_KEYS:
            out[k] = v
        elif k in known:
            out[k] = json.loads(v)
        else:  # a key this version does not know: JSON where it parses, else the text
            try:
                out[k] = json.loads(v)
            except ValueError:
                out[k] = v
    if "status" in out:  # the end record: a reason that was None is absent
        out.setdefault("reason", None)
    return out


def log_offset_ns(meta: dict[str, Any]) -> int:
    """What ``log_time`` adds to the master clock in a file with this episode metadata (0 before format 2)."""
    if int(meta.get("format_version") or 1) < 2:
        return 0
    offsets = meta.get("clock_offsets") or {}
    return int(offsets.get("wall_minus_master_ns") or 0) if isinstance(offsets, dict) else 0


class _Fsyncer:
    """fsync of one open file on a thread of its own, when asked (``request``): the writer has written each chunk by
    then (the kernel holds it, so a kill loses none of it), and a power loss loses at most what the last fsync had
    not covered. An fsync's error waits in ``error`` for the writer's next sync."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._wanted = threading.Event()
        self._stopping = False
        self.error: OSError | None = None
        self._thread = threading.Thread(target=self._run, name="magvla-fsync", daemon=True)
        self._thread.start()

    def request(self) -> None:
        self._wanted.set()

    def _run(self) -> None:
        while True:
            self._wanted.wait()
            self._wanted.clear()
            if self._stopping:
                return
            try:
                os.fsync(self._fd)
            except OSError as exc:
                self.error = exc

    def stop(self) -> None:
        """After the fsync in progress, if any (the caller then fsyncs for the last time itself)."""
        self._stopping = True
        self._wanted.set()
        self._thread.join()


class EpisodeWriter:
    """Append-only writer of one raw episode.

    Args:
        path: The episode file (``episode_NNNNNN.mcap``).
        meta: The ``magvla.episode`` metadata (keys: ``EPISODE_META_KEYS``).
        with_ground_truth: Register the ``/sim/ground_truth`` channel (simulated sessions).
        flush_interval_s: Longest time between fsyncs, wall clock or episode time.
    """

    def __init__(
        self,
        path: Path,
        meta: dict[str, Any],
        with_ground_truth: bool = False,
        flush_interval_s: float = FLUSH_INTERVAL_S,
    ) -> None:
        missing = [k for k in EPISODE_META_KEYS if k not in meta]
        if missing:
            raise ValueError(f"episode metadata lacks {', '.join(missing)}")
        self.path = Path(path)
        self._file = open(self.path, "xb")  # never overwrite a recording  # noqa: SIM115
        self._mcap = Writer(self._file, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD, enable_data_crcs=True)
        self._guard(lambda: self._mcap.start(profile=PROFILE, library=f"magvla {meta['software_version']}"))
        self._channels: dict[str, int] = {}
        image_schema = CompressedImage.get_schema()
        sid = self._mcap.register_schema(image_schema.name, image_schema.encoding, image_schema.data)
        self._channels[IMAGE_TOPIC] = self._mcap.register_channel(IMAGE_TOPIC, "protobuf", sid)
        schema_ids: dict[str, int] = {}
        for topic, name in TOPIC_SCHEMAS.items():
            if topic == "/sim/ground_truth" and not with_ground_truth:
                continue
            if name not in schema_ids:
                props = JSON_SCHEMAS[name]
                body = {"title": name, "type": "object", "properties": props, "required": list(props)}
                schema_ids[name] = self._mcap.register_schema(name, "jsonschema", json.dumps(body).encode())
            self._channels[topic] = self._mcap.register_channel(topic, "json", schema_ids[name])
        self._version = int(meta["format_version"] or 1)
        self._log_offset_ns = log_offset_ns(meta)
        self._guard(lambda: self._mcap.add_metadata("magvla.episode", encode_metadata(meta, self._version)))
        self._flush_interval_s = flush_interval_s
        self._last_flush_wall = time.monotonic()
        self._last_flush_log_ns: int | None = None
        self.frames = 0
        self.bytes_written = 0
        self._closed = False
        self._fsyncer = _Fsyncer(self._file.fileno())
        try:
            self._sync()
        except BaseException:
            self.abandon()  # no writer comes back to close: its file handle and fsync thread end here
            raise

    # -- writing ---------------------------------------------------------------------------------------------
    def write_frame(self, frame: CameraFrame, jpeg: bytes | None = None, frame_id: str = "microscope") -> None:
        """One camera frame (JPEG-encoded here unless ``jpeg`` is given)."""
        data = jpeg if jpeg is not None else encode_jpeg(frame.image, 90)
        device_ns = round(frame.device_time_s * 1e9) if frame.device_time_s is not None else frame.host_ns
        msg = CompressedImage(
            timestamp=Timestamp(device_ns // 1_000_000_000, device_ns % 1_000_000_000),
            frame_id=frame_id,
            data=data,
            format="jpeg",
        )
        self._add(IMAGE_TOPIC, frame.host_ns, device_ns, frame.seq, msg.encode())
        self.frames += 1

    def write_json(self, topic: str, payload: dict[str, Any], seq: int = 0, device_time_s: float | None = None) -> None:
        """One JSON message; ``payload`` must hold the schema's fields (``host_ns`` first of all)."""
        host_ns = int(payload["host_ns"])
        publish = round(device_time_s * 1e9) if device_time_s is not None else host_ns
        self._add(topic, host_ns, publish, seq, json.dumps(payload, separators=(",", ":")).encode())

    def write_event(self, host_ns: int, kind: str, **detail: Any) -> None:
        self.write_json("/events", {"host_ns": host_ns, "kind": kind, "detail": detail})

    def _add(self, topic: str, log_ns: int, publish_ns: int, seq: int, data: bytes) -> None:
        channel = self._channels[topic]
        log_time = log_ns + self._log_offset_ns
        self._guard(
            lambda: self._mcap.add_message(
                channel, log_time=log_time, data=data, publish_time=publish_ns, sequence=seq & 0xFFFFFFFF
            )
        )
        self.bytes_written += len(data)
        if self._last_flush_log_ns is None:
            self._last_flush_log_ns = log_ns
        now = time.monotonic()
        if (
            now - self._last_flush_wall >= self._flush_interval_s
            or log_ns - self._last_flush_log_ns >= self._flush_interval_s * 1e9
        ):
            self._last_flush_log_ns = log_ns
            self._sync()

    # -- durability ------------------------------------------------------------------------------------------
    def _guard(self, op: Any) -> None:
        try:
            op()
        except OSError as exc:
            if exc.errno == errno.ENOSPC:
                raise DiskFullError(errno.ENOSPC, "disk full", str(self.path)) from exc
            raise

    def _sync(self) -> None:
        """Close the open chunk and write it (everything so far survives a kill), then ask for an fsync (a power
        loss); an earlier fsync's error is raised here."""
        self._guard(self._mcap.flush)
        self._guard(self._fsync_error)
        self._fsyncer.request()
        self._last_flush_wall = time.monotonic()

    def _fsync_error(self) -> None:
        error, self._fsyncer.error = self._fsyncer.error, None
        if error is not None:
            raise error

    def close(self, end: dict[str, Any]) -> None:
        """Write the ``magvla.episode_end`` metadata and the index, fsync, close."""
        if self._closed:
            return
        missing = [k for k in EPISODE_END_KEYS if k not in end]
        if missing:
            raise ValueError(f"episode end metadata lacks {', '.join(missing)}")
        self._guard(lambda: self._mcap.add_metadata("magvla.episode_end", encode_metadata(end, self._version)))
        self._guard(self._mcap.finish)
        self._fsyncer.stop()
        self._guard(lambda: os.fsync(self._file.fileno()))
        self._guard(self._fsync_error)
        self._file.close()
        self._closed = True

    def abandon(self) -> None:
        """Close the file handle without finishing (what is fsynced stays recoverable)."""
        if not self._closed:
            self._closed = True
            self._fsyncer.stop()
            with contextlib.suppress(OSError):
                self._file.close()
