"""Where a LeRobot v3 split keeps an episode's video: by LeRobot's own metadata (``meta/info.json``'s
``video_path`` template and the episode's ``videos/<key>/chunk_index``, ``file_index``, ``from_timestamp``,
``to_timestamp``), never a layout spelled out here, so a LeRobot that files its videos elsewhere still reads.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from magvla_data.contract import IMAGE_KEY
from magvla_data.errors import BadInput
from magvla_data.paths import inside


def video_file(split_root: Path, info: Mapping[str, Any], episode: Mapping[str, Any], key: str = IMAGE_KEY) -> Path:
    """The MP4 that holds ``episode``'s frames (``episode``: its row of meta/episodes; ``info``: meta/info.json)."""
    where = f"{Path(split_root) / 'meta' / 'info.json'}: video_path"
    template = info.get("video_path")
    try:
        relative = str(template).format(
            video_key=key,
            chunk_index=int(episode[f"videos/{key}/chunk_index"]),
            file_index=int(episode[f"videos/{key}/file_index"]),
        )
    except (KeyError, IndexError, AttributeError, ValueError, TypeError) as exc:
        raise BadInput(f"{where}: {template!r} is not LeRobot's video path template ({exc!r})") from None
    return inside(Path(split_root), relative, where)


def video_span_s(episode: Mapping[str, Any], key: str = IMAGE_KEY) -> tuple[float, float]:
    """(from, to) seconds of ``episode``'s frames inside its video file."""
    return float(episode[f"videos/{key}/from_timestamp"]), float(episode[f"videos/{key}/to_timestamp"])
