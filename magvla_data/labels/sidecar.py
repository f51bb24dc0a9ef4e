"""Where the labels live and how they are checked: the sidecar next to each raw episode, and manual overrides.

    episode_NNNNNN.labels.json            EpisodeLabels (written atomically by label-phases)
    episode_NNNNNN.labels.override.json   {"ranges": [[first_frame, last_frame (inclusive, -1 = end), phase]]}

A sidecar is read back checked (``read_sidecar``): one 0/1 label per frame, labelled under the episode's current
curation trim; anything else names the file and says to run label-phases again.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from magvla_data.atomic import write_atomic
from magvla_data.errors import BadInput

LABELS_VERSION = 1


@dataclass
class EpisodeLabels:
    """The labels of one episode (what the sidecar holds)."""

    episode: str
    task: str
    frames: int
    labels: list[int]
    switch_frame: int | None
    switch_time_s: float | None
    confidence: float
    low_confidence: bool
    source: str  # "auto" or "auto+override"
    cues: dict[str, Any] = field(default_factory=dict)
    ground_truth: dict[str, Any] | None = None
    span: dict[str, Any] | None = None  # the kept span labelled (a trim): start_s, end_s, first_frame; None = all

    def to_json(self) -> dict[str, Any]:
        return {"format_version": LABELS_VERSION} | asdict(self)


def sidecar_path(episode_path: Path) -> Path:
    return episode_path.with_suffix(".labels.json")


def override_path(episode_path: Path) -> Path:
    return episode_path.with_suffix(".labels.override.json")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _override_labels(data: Any, frames: int) -> list[int] | str:
    """The override's labels over ``frames`` frames (None where it says nothing), or what is wrong with it."""
    if not isinstance(data, dict) or not isinstance(data.get("ranges"), list) or not data["ranges"]:
        return 'needs a non-empty list under "ranges"'
    out: list[int] = []
    previous_last = -1
    for r in data["ranges"]:
        if not (isinstance(r, list) and len(r) == 3 and all(_is_int(v) for v in r)):
            return f"range {r!r} is not three integers [first, last, phase]"
        first, last, phase = r
        last = frames - 1 if last == -1 else last
        if phase not in (0, 1):
            return f"range {r!r}: phase must be 0 (approach) or 1 (transport)"
        if not 0 <= first <= last < frames:
            return f"range {r!r} is outside frames 0..{frames - 1}"
        if first <= previous_last:
            return f"range {r!r} overlaps or comes before the range ending at frame {previous_last}"
        previous_last = last
        out.append(first)
    return out


def apply_override(
    labels: EpisodeLabels,
    override_file: Path,
    frame_s: np.ndarray | None = None,
    first_frame: int = 0,
    recorded_frames: int | None = None,
) -> EpisodeLabels:
    """Replace the labels in the override's frame ranges (precedence over the automatic labels).

    Ranges must be integers, in increasing order and non-overlapping, and the result must stay monotonic
    (approach, then transport). ``frame_s`` (seconds of each frame) updates ``switch_time_s``. Ranges count the
    recorded file's frames; for a trimmed episode ``labels`` start at recorded frame ``first_frame`` of
    ``recorded_frames`` and the ranges are clipped to the kept span.
    """
    if not override_file.is_file():
        raise BadInput(f"{override_file}: not a file (an override is a JSON file)")
    try:
        data = json.loads(override_file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BadInput(f"{override_file}: not valid JSON ({exc})") from None
    total = recorded_frames if recorded_frames is not None else labels.frames
    problem = _override_labels(data, total)
    if isinstance(problem, str):
        raise BadInput(f'{override_file}: bad override: {problem}; expected {{"ranges": [[first, last, phase]]}}')
    out = list(labels.labels)
    for first, last, phase in data["ranges"]:
        last = total - 1 if last == -1 else last
        lo, hi = max(first - first_frame, 0), min(last - first_frame, labels.frames - 1)
        if lo <= hi:
            out[lo : hi + 1] = [phase] * (hi - lo + 1)
    if any(a > b for a, b in zip(out, out[1:], strict=False)):
        back = next(i for i in range(1, len(out)) if out[i - 1] > out[i])
        raise BadInput(
            f"{override_file}: bad override: the labels go back from transport to approach at frame {back} "
            "(phases are monotonic: approach, then transport)"
        )
    switch = next((i for i, p in enumerate(out) if p == 1), None)
    labels.labels, labels.source, labels.low_confidence = out, "auto+override", False
    labels.switch_frame = switch
    if frame_s is not None:
        labels.switch_time_s = None if switch is None else round(float(frame_s[switch]), 4)
    return labels


def write_sidecar(path: Path, labels: EpisodeLabels) -> None:
    write_atomic(path, json.dumps(labels.to_json()))


def span_of(trim: tuple[float, float] | None) -> dict[str, float] | None:
    """What a sidecar records of the trim it was labelled under."""
    return None if trim is None else {"start_s": trim[0], "end_s": trim[1]}


def read_sidecar(
    episode_path: Path, frames: int | None = None, trim: tuple[float, float] | None = None
) -> dict[str, Any]:
    """The episode's labels sidecar, checked: a label (0 or 1) per frame (``frames`` when known), labelled under
    the episode's current ``trim`` (curation)."""
    path = sidecar_path(episode_path)
    if not path.is_file():
        if path.exists():
            raise BadInput(f"{path}: not a file (expected the episode's phase labels)")
        raise BadInput(f"{episode_path}: no phase labels (run magvla label-phases first)")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BadInput(f"{path}: not valid JSON ({exc})") from None
    labels = data.get("labels") if isinstance(data, dict) else None
    if not isinstance(labels, list) or not all(_is_int(v) and v in (0, 1) for v in labels):
        raise BadInput(f'{path}: damaged labels (needs "labels": a list of 0/1; run magvla label-phases again)')
    span = data.get("span")
    if (None if not isinstance(span, dict) else {k: span.get(k) for k in ("start_s", "end_s")}) != span_of(trim):
        now = f"trimmed to {trim[0]:g}-{trim[1]:g} s" if trim else "not trimmed"
        raise BadInput(f"{path}: labelled under another trim (the episode is now {now}); run magvla label-phases again")
    if frames is not None and len(labels) != frames:
        raise BadInput(
            f"{path}: {len(labels)} labels for {frames} frames (stale or damaged; run magvla label-phases again)"
        )
    return data
