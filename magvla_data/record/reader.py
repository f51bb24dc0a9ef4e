"""Read raw episode files, finished or not.

Reading is linear (``mcap.stream_reader.StreamReader``), so a file cut short by a crash yields everything up to the
last complete chunk; ``complete`` says whether the file was finished (footer and ``magvla.episode_end`` present).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from magvla_data.record.writer import IMAGE_TOPIC


class RawEpisodeError(ValueError):
    """A raw episode file that cannot be read; the message names the file and the cause."""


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

    @property
    def status(self) -> str:
        if self.end is not None:
            return str(self.end.get("status", "complete"))
        return "incomplete"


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


def iter_records(path: Path) -> Iterator[Any]:
    """MCAP records of ``path`` in file order, stopping quietly where a crashed file ends."""
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=False)
        try:
            yield from reader.records
        except (McapError, EOFError, ValueError, OSError, IndexError, struct.error):
            return  # a file cut short (crash, kill): everything before the cut has been yielded


def read_episode(path: Path, with_frames: bool = True) -> RawEpisode:
    """Read a raw episode; ``with_frames=False`` skips the image payloads (fast, for metadata and states)."""
    path = Path(path)
    if not path.is_file():
        raise RawEpisodeError(f"{path}: no such raw episode file")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    meta: dict[str, Any] | None = None
    episode = RawEpisode(path=path, meta={}, end=None, complete=False)
    for record in iter_records(path):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
            schema = schemas.get(record.schema_id)
            episode.schemas[record.topic] = (schema.name if schema else "", record.message_encoding)
            episode.topics.setdefault(record.topic, [])
        elif isinstance(record, Metadata):
            values = {k: json.loads(v) for k, v in record.metadata.items()}
            if record.name == "magvla.episode":
                meta = values
            elif record.name == "magvla.episode_end":
                episode.end = values
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            if channel is None:
                continue
            episode.last_log_ns = max(episode.last_log_ns, record.log_time)
            if channel.topic == IMAGE_TOPIC:
                if with_frames:
                    _, jpeg, _ = decode_compressed_image(record.data)
                    episode.frames.append(FrameRecord(record.log_time, record.publish_time, record.sequence, jpeg))
                else:
                    episode.frames.append(FrameRecord(record.log_time, record.publish_time, record.sequence, b""))
            else:
                episode.topics[channel.topic].append(json.loads(record.data))
        elif isinstance(record, Footer):
            episode.complete = episode.end is not None
    if meta is None:
        raise RawEpisodeError(f"{path}: not a magvla raw episode (no magvla.episode metadata)")
    episode.meta = meta
    return episode
