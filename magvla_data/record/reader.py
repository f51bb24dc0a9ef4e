"""Read raw episode files, finished or not, checking their integrity.

Reading is linear, so a file cut short by a crash yields everything up to the last complete chunk; ``complete``
says whether the file was finished (footer and ``magvla.episode_end`` present). Every chunk is checked against its
CRC (and a finished file against its data-section CRC): a damaged chunk is left out and recorded, never passed on
silently. ``RawEpisode.problems()`` lists what is wrong, against the manifest's frame count where given.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import cv2
import lz4.frame
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError

from magvla_data.errors import BadInput
from magvla_data.record.validate import end_problem, message_problem, meta_problem
from magvla_data.record.writer import IMAGE_TOPIC, decode_metadata, log_offset_ns


class RawEpisodeError(BadInput):
    """A raw episode file that cannot be read; the message names the file and the cause."""


class DamagedEpisodeError(RawEpisodeError):
    """A raw episode that fails its integrity check; the message names the file and what is damaged."""


@dataclass(frozen=True)
class FrameRecord:
    """One stored camera frame."""

    host_ns: int
    device_ns: int
    seq: int
    jpeg: bytes

    def decode(self) -> np.ndarray:
        """(H, W, 3) RGB uint8."""
        bgr = cv2.imdecode(np.frombuffer(self.jpeg, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise RawEpisodeError(f"frame {self.seq}: not a decodable JPEG")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@dataclass
class RawEpisode:
    """Everything in one raw episode file."""

    path: Path
    meta: dict[str, Any]
    end: dict[str, Any] | None
    complete: bool
    frames: list[FrameRecord] = field(default_factory=list)
    topics: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    schemas: dict[str, tuple[str, str]] = field(default_factory=dict)  # topic -> (schema name, encoding)
    last_log_ns: int = 0
    scan: Scan = field(default_factory=lambda: Scan())
    bad_frames: int = 0  # stored frames that are not a whole JPEG (counted when frames are read)

    @property
    def status(self) -> str:
        if self.end is not None:
            return str(self.end.get("status", "complete"))
        return "incomplete"

    def problems(self, expected_frames: int | None = None) -> list[str]:
        """What is wrong with this file, in words (empty when it is intact).

        ``expected_frames`` is what the session manifest says a finished episode holds; such an episode must also
        reach its end record and footer.
        """
        out = []
        start = int(self.meta.get("start_host_ns", 0) or 0)
        for d in self.scan.damage:
            where = f" at byte {d.offset}" if d.offset >= 0 else ""
            span = ""
            if d.start_ns is not None and d.end_ns is not None and d.end_ns >= d.start_ns > 0:
                span = f" ({(d.start_ns - start) / 1e9:.2f}-{(d.end_ns - start) / 1e9:.2f} s lost)"
            out.append(f"{d.cause}{where}{span}")
        if self.bad_frames:
            out.append(f"{self.bad_frames} frame(s) are not whole JPEG images")
        if expected_frames is not None:  # the manifest says the episode is finished
            if not self.complete:
                end = self.scan.truncated_at if self.scan.truncated_at is not None else self.scan.size
                out.append(f"the file is cut short (it ends at byte {end} without its end record and footer)")
            if expected_frames != len(self.frames):
                out.append(f"the manifest says {expected_frames} frames, the file holds {len(self.frames)}")
        end_frames = (self.end or {}).get("frames")
        if isinstance(end_frames, int) and end_frames != len(self.frames) and end_frames != expected_frames:
            out.append(f"its end record says {end_frames} frames, the file holds {len(self.frames)}")
        return out


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, i
        shift += 7


def decode_compressed_image(data: bytes) -> tuple[int, bytes, str]:
    """(timestamp ns, image bytes, format) from a foxglove.CompressedImage protobuf message."""
    i, ts_ns, payload, fmt = 0, 0, b"", ""
    while i < len(data):
        key, i = _varint(data, i)
        field_no, wire = key >> 3, key & 7
        if wire == 0:
            _, i = _varint(data, i)
            continue
        if wire != 2:
            raise RawEpisodeError(f"unexpected protobuf wire type {wire} in CompressedImage")
        n, i = _varint(data, i)
        chunk, i = data[i : i + n], i + n
        if field_no == 1:  # Timestamp {sec = 1, nsec = 2}
            j, sec, nsec = 0, 0, 0
            while j < len(chunk):
                k, j = _varint(chunk, j)
                v, j = _varint(chunk, j)
                sec, nsec = (v, nsec) if k >> 3 == 1 else (sec, v)
            ts_ns = sec * 1_000_000_000 + nsec
        elif field_no == 2:
            payload = bytes(chunk)
        elif field_no == 3:
            fmt = chunk.decode()
    return ts_ns, payload, fmt


MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_READERS: dict[int, Callable[[ReadDataStream, int], Any]] = {
    Opcode.HEADER: lambda s, n: Header.read(s),
    Opcode.FOOTER: lambda s, n: Footer.read(s),
    Opcode.SCHEMA: lambda s, n: Schema.read(s),
    Opcode.CHANNEL: lambda s, n: Channel.read(s),
    Opcode.MESSAGE: lambda s, n: Message.read(s, n),
    Opcode.CHUNK: lambda s, n: Chunk.read(s),
    Opcode.METADATA: lambda s, n: Metadata.read(s),
    Opcode.DATA_END: lambda s, n: DataEnd.read(s),
}
_KNOWN_OPCODES = {int(o) for o in Opcode}


@dataclass(frozen=True)
class Damage:
    """A part of an episode file that failed its integrity check (and was left out of what was read).

    Args:
        offset: Byte offset of the damaged record.
        cause: What is wrong.
        start_ns: First message time (log_time) the damaged part held, where known.
        end_ns: Last message time it held, where known.
    """

    offset: int
    cause: str
    start_ns: int | None = None
    end_ns: int | None = None


@dataclass
class Scan:
    """What a linear read of an episode file found: damage, where the file ends early, whether the footer came."""

    size: int = 0
    damage: list[Damage] = field(default_factory=list)
    truncated_at: int | None = None
    footer: bool = False


_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time


def chunk_records(chunk: Chunk) -> list[Any]:
    """The records of a chunk, its uncompressed CRC checked (CRCValidationError): what mcap's ``breakup_chunk``
    returns, each message framed by one ``struct`` unpack rather than field by field through a stream (a whole
    episode reads faster by that much: docs/benchmarks.md)."""
    if chunk.compression == "zstd":
        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        data = lz4.frame.decompress(chunk.data)
    elif not chunk.compression:
        data = chunk.data
    else:
        raise ValueError(f"unknown chunk compression {chunk.compression!r}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise CRCValidationError(chunk.uncompressed_crc, zlib.crc32(data), chunk)
    records: list[Any] = []
    i, end = 0, len(data)
    while i < end:
        if i + 9 > end:
            raise ValueError("a record overruns the chunk")
        opcode = data[i]
        (length,) = struct.unpack_from("<Q", data, i + 1)
        body, i = i + 9, i + 9 + length
        if i > end:
            raise ValueError("a record overruns the chunk")
        if opcode == Opcode.MESSAGE:
            if length < _MESSAGE_HEAD.size:
                raise ValueError("a message record is too short")
            channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, body)
            records.append(Message(channel_id, log_time, data[body + _MESSAGE_HEAD.size : i], publish_time, sequence))
        elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
            reader = Channel if opcode == Opcode.CHANNEL else Schema
            records.append(reader.read(ReadDataStream(BytesIO(data[body:i]))))
    return records


def iter_records(path: Path, scan: Scan | None = None) -> Iterator[Any]:
    """MCAP records of ``path`` in file order, every chunk checked against its CRC.

    A damaged chunk (CRC mismatch, undecodable) is left out and noted in ``scan.damage`` with the message times it
    held; reading goes on with the next record. A file cut short (crash, kill) yields everything before the cut and
    sets ``scan.truncated_at``. A record that cannot be framed ends the read (noted as damage).
    """
    scan = scan if scan is not None else Scan()
    with open(path, "rb") as f:
        scan.size = size = os.fstat(f.fileno()).st_size
        magic = f.read(8)
        if magic != MCAP_MAGIC:
            if len(magic) < 8:
                scan.truncated_at = 0
            else:
                scan.damage.append(Damage(0, "not an MCAP file (bad magic bytes)"))
            return
        crc = zlib.crc32(magic)
        offset = 8
        while True:
            head = f.read(9)
            if len(head) < 9:
                scan.truncated_at = offset
                return
            opcode, length = struct.unpack("<BQ", head)
            if opcode not in _KNOWN_OPCODES:
                scan.damage.append(Damage(offset, f"unreadable record (opcode 0x{opcode:02x}); the rest is lost"))
                return
            if offset + 9 + length > size:
                scan.truncated_at = offset
                return
            body = f.read(length)
            start, offset = offset, offset + 9 + length
            reader = _RECORD_READERS.get(opcode)
            if reader is None:  # indexes and statistics: not needed to read an episode
                crc = zlib.crc32(body, zlib.crc32(head, crc))
                continue
            try:
                record = reader(ReadDataStream(BytesIO(body)), length)
            except Exception as exc:  # noqa: BLE001 - any parse failure is damage, named below
                scan.damage.append(Damage(start, f"unreadable {Opcode(opcode).name.lower()} record ({exc})"))
                crc = zlib.crc32(body, zlib.crc32(head, crc))
                continue
            if isinstance(record, DataEnd):
                if record.data_section_crc and record.data_section_crc != crc and not scan.damage:
                    scan.damage.append(
                        Damage(start, "data section CRC mismatch (a record outside the chunks is damaged)")
                    )
                continue
            crc = zlib.crc32(body, zlib.crc32(head, crc))
            if isinstance(record, Chunk):
                try:
                    records = chunk_records(record)
                except Exception as exc:  # noqa: BLE001 - CRC mismatch or undecodable chunk
                    cause = "chunk fails its CRC" if isinstance(exc, CRCValidationError) else f"bad chunk ({exc})"
                    scan.damage.append(Damage(start, cause, record.message_start_time, record.message_end_time))
                    continue
                yield from records
                continue
            yield record
            if isinstance(record, Footer):
                scan.footer = True
                return


def _looks_like_jpeg(data: bytes) -> bool:
    return data[:2] == b"\xff\xd8" and data.rstrip(b"\x00")[-2:] == b"\xff\xd9"


def read_episode(path: Path, with_frames: bool = True, topics: set[str] | None = None) -> RawEpisode:
    """Read a raw episode; ``with_frames=False`` skips the image payloads (fast, for metadata and states), and
    ``topics`` (when given) reads only those message topics besides the frames (the others stay empty).

    Damage is never silent: ``episode.scan`` holds what failed its integrity check and ``episode.problems()`` says
    it in words. Raises RawEpisodeError when the file is missing or holds no magvla episode at all.
    """
    path = Path(path)
    if not path.is_file():
        raise RawEpisodeError(f"{path}: no such raw episode file")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    meta: dict[str, Any] | None = None
    version, offset_ns = 1, 0
    episode = RawEpisode(path=path, meta={}, end=None, complete=False)
    scan = episode.scan
    malformed: dict[str, list[Any]] = {}  # topic -> [count, index of the first, its problem, first, last host_ns]
    for record in iter_records(path, scan):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
            schema = schemas.get(record.schema_id)
            episode.schemas[record.topic] = (schema.name if schema else "", record.message_encoding)
            episode.topics.setdefault(record.topic, [])
        elif isinstance(record, Metadata):
            try:
                values = decode_metadata(record.metadata, None if meta is None else version)
                if record.name == "magvla.episode":
                    version = int(values.get("format_version") or 1)
                    offset_ns = log_offset_ns(values)
            except (ValueError, TypeError):
                scan.damage.append(Damage(-1, f"metadata {record.name!r} is not valid"))
                continue
            if record.name == "magvla.episode" and (why := meta_problem(values)) is not None:
                raise RawEpisodeError(f"{path}: not a valid magvla episode (its magvla.episode record: {why})")
            if record.name == "magvla.episode_end" and (why := end_problem(values)) is not None:
                scan.damage.append(Damage(-1, f"metadata 'magvla.episode_end': {why}"))
                continue  # the episode reads as unfinished, and damaged; its data stays readable
            if record.name == "magvla.episode":
                meta = values
            elif record.name == "magvla.episode_end":
                episode.end = values
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            if channel is None:
                continue
            host_ns = record.log_time - offset_ns  # the master clock (log_time is on the wall clock from format 2)
            episode.last_log_ns = max(episode.last_log_ns, host_ns)
            if channel.topic == IMAGE_TOPIC:
                jpeg = b""
                if with_frames:
                    try:
                        _, jpeg, _ = decode_compressed_image(record.data)
                    except (RawEpisodeError, IndexError, UnicodeDecodeError):
                        jpeg = b""
                    if not _looks_like_jpeg(jpeg):
                        episode.bad_frames += 1
                episode.frames.append(FrameRecord(host_ns, record.publish_time, record.sequence, jpeg))
            elif topics is None or channel.topic in topics:
                messages = episode.topics[channel.topic]
                try:
                    message = json.loads(record.data)
                except (json.JSONDecodeError, UnicodeDecodeError):
                    scan.damage.append(Damage(-1, f"a {channel.topic} message is not valid JSON", host_ns))
                    continue
                why = message_problem(channel.topic, message)
                if why is not None:  # left out, and named: the episode reads as damaged
                    seen = malformed.setdefault(channel.topic, [0, len(messages), why, host_ns, host_ns])
                    seen[0] += 1
                    seen[4] = host_ns
                    continue
                messages.append(message)
        elif isinstance(record, Footer):
            episode.complete = episode.end is not None
    for topic, (count, first, why, first_ns, last_ns) in malformed.items():
        what = f"{topic} message {first}: {why}" + (f" (and {count - 1} more like it)" if count > 1 else "")
        scan.damage.append(Damage(-1, what, first_ns, last_ns))
    if meta is None:
        if scan.damage:
            raise RawEpisodeError(
                f"{path}: damaged beyond reading ({scan.damage[0].cause} at byte {scan.damage[0].offset})"
            )
        if scan.truncated_at is not None and scan.truncated_at < 4096:
            raise RawEpisodeError(f"{path}: cut short at byte {scan.truncated_at}, before any episode data")
        raise RawEpisodeError(f"{path}: not a magvla raw episode (no magvla.episode metadata)")
    episode.meta = meta
    if offset_ns:  # damage times on the master clock, like everything else read
        scan.damage = [
            Damage(d.offset, d.cause, *(None if t is None else t - offset_ns for t in (d.start_ns, d.end_ns)))
            if d.start_ns is not None and d.offset >= 0
            else d
            for d in scan.damage
        ]
    return episode


def read_first_frame(path: Path) -> FrameRecord | None:
    """The episode's first stored camera frame, read from the start of the file only (None when it holds none).

    The chunks read on the way are checked as ``read_episode`` checks them; a file that is not an MCAP file, or
    a frame that is not a whole JPEG, raises RawEpisodeError.
    """
    path = Path(path)
    if not path.is_file():
        raise RawEpisodeError(f"{path}: no such raw episode file")
    scan = Scan()
    image_channels: set[int] = set()
    offset_ns = 0
    for record in iter_records(path, scan):
        if isinstance(record, Channel) and record.topic == IMAGE_TOPIC:
            image_channels.add(record.id)
        elif isinstance(record, Metadata) and record.name == "magvla.episode":
            try:
                offset_ns = log_offset_ns(decode_metadata(record.metadata, None))
            except (ValueError, TypeError):
                raise RawEpisodeError(f"{path}: its magvla.episode metadata is not valid") from None
        elif isinstance(record, Message) and record.channel_id in image_channels:
            try:
                _, jpeg, _ = decode_compressed_image(record.data)
            except (RawEpisodeError, IndexError, UnicodeDecodeError):
                jpeg = b""
            if not _looks_like_jpeg(jpeg):
                raise RawEpisodeError(f"{path}: its first frame is not a whole JPEG image")
            return FrameRecord(record.log_time - offset_ns, record.publish_time, record.sequence, jpeg)
    if scan.damage and scan.damage[0].offset == 0:
        raise RawEpisodeError(f"{path}: {scan.damage[0].cause}")
    return None


def read_checked(path: Path, frames: int, status: str) -> RawEpisode:
    """A finished episode the manifest lists with ``frames`` frames; DamagedEpisodeError names every problem.

    A missing file, a file that cannot be read and a file that fails ``problems(frames)`` are all damage.
    """
    if not path.exists():
        raise DamagedEpisodeError(f"{path}: missing (the session manifest lists it as {status}, {frames} frames)")
    try:
        raw = read_episode(path)
    except DamagedEpisodeError:
        raise
    except RawEpisodeError as exc:
        raise DamagedEpisodeError(f"{path}: damaged: {str(exc).removeprefix(f'{path}: ')}") from None
    problems = raw.problems(frames)
    if problems:
        raise DamagedEpisodeError(f"{path}: damaged: {'; '.join(problems)}")
    return raw
