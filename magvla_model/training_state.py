"""A checkpoint's training state as safetensors + JSON: nothing in a run folder is ever unpickled.

    checkpoints/step-NNNNNN/
      training_state.safetensors   every tensor of the state, flat, under the names the JSON gives
      training_state.json          the state's structure: {"format": 1, "tensors_sha256": ..., "state": tree}

The tree is JSON with three tagged nodes, so that what torch's optimiser and scheduler state dicts hold comes back
exactly: ``{"$tensor": name}``, ``{"$tuple": [...]}`` and ``{"$dict": [[key, value], ...]}`` (a dict whose keys
are not all strings, such as an optimiser's per-parameter state). Everything else is plain JSON (numbers, strings,
booleans, null, lists, string-keyed objects). The JSON holds the sha256 of the tensors file, so a checkpoint whose
bytes changed after it was written is named as damaged instead of resuming from wrong weights.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load, save

from magvla_data.atomic import write_atomic
from magvla_data.errors import BadInput

FORMAT = 1
TENSORS = "training_state.safetensors"
STRUCTURE = "training_state.json"
LEGACY_PICKLE = "training_state.pt"

__all__ = ["FORMAT", "STRUCTURE", "TENSORS", "DamagedCheckpoint", "load_training_state", "save_training_state"]


class DamagedCheckpoint(BadInput):
    """A checkpoint folder whose training state is missing, cut short, altered or not in magvla's format."""


def save_training_state(folder: Path, state: dict[str, Any]) -> None:
    """Write ``state`` (tensors, numbers, strings, lists, tuples, dicts) into ``folder`` as the two files."""
    tensors: dict[str, torch.Tensor] = {}
    tree = _encode(state, tensors)
    blob = save({k: v.detach().cpu().contiguous().clone() for k, v in tensors.items()})
    write_atomic(folder / TENSORS, blob)
    doc = {"format": FORMAT, "tensors_sha256": hashlib.sha256(blob).hexdigest(), "state": tree}
    write_atomic(folder / STRUCTURE, json.dumps(doc))


def load_training_state(folder: Path) -> dict[str, Any]:
    """The state ``save_training_state`` wrote to ``folder``; DamagedCheckpoint names the file and the cause."""
    folder = Path(folder)
    structure, tensors_path = folder / STRUCTURE, folder / TENSORS
    if not structure.is_file() and (folder / LEGACY_PICKLE).is_file():
        raise DamagedCheckpoint(
            f"{folder / LEGACY_PICKLE}: a pickled training state from an older magvla; it is not loaded "
            "(unpickling a file can run code). Start a new run, or train on from its policy/ folder"
        )
    for path in (structure, tensors_path):
        if not path.is_file():
            raise DamagedCheckpoint(f"{path}: missing (the checkpoint is incomplete)")
    try:
        doc = json.loads(structure.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DamagedCheckpoint(f"{structure}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or not isinstance(doc.get("tensors_sha256"), str):
        raise DamagedCheckpoint(f"{structure}: not a magvla training state (format {FORMAT} expected)")
    blob = tensors_path.read_bytes()
    if hashlib.sha256(blob).hexdigest() != doc["tensors_sha256"]:
        raise DamagedCheckpoint(f"{tensors_path}: its bytes changed after it was written (checksum mismatch)")
    try:
        tensors = load(blob)
    except (SafetensorError, ValueError) as exc:  # cannot happen with a matching checksum, unless forged
        raise DamagedCheckpoint(f"{tensors_path}: not a safetensors file ({exc})") from None
    try:
        state = _decode(doc.get("state"), tensors)
    except (KeyError, TypeError, ValueError) as exc:
        raise DamagedCheckpoint(f"{structure}: damaged state tree ({exc})") from None
    if not isinstance(state, dict):
        raise DamagedCheckpoint(f"{structure}: the state is not a mapping")
    return state


def _encode(value: Any, tensors: dict[str, torch.Tensor]) -> Any:
    if isinstance(value, torch.Tensor):
        name = str(len(tensors))
        tensors[name] = value
        return {"$tensor": name}
    if isinstance(value, bool | str) or value is None:
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return {"$float": repr(value)}
        return value
    if isinstance(value, tuple):
        return {"$tuple": [_encode(v, tensors) for v in value]}
    if isinstance(value, list):
        return [_encode(v, tensors) for v in value]
    if isinstance(value, dict):
        if all(isinstance(k, str) and not k.startswith("$") for k in value):
            return {k: _encode(v, tensors) for k, v in value.items()}
        if not all(isinstance(k, str | int) and not isinstance(k, bool) for k in value):
            raise TypeError(f"training state keys must be strings or integers, got {list(value)[:3]!r}")
        return {"$dict": [[k, _encode(v, tensors)] for k, v in value.items()]}
    raise TypeError(f"cannot save a {type(value).__name__} in a training state")


def _decode(node: Any, tensors: dict[str, torch.Tensor]) -> Any:
    if isinstance(node, list):
        return [_decode(v, tensors) for v in node]
    if not isinstance(node, dict):
        if node is None or isinstance(node, bool | int | float | str):
            return node
        raise TypeError(f"unexpected {type(node).__name__}")
    if len(node) == 1:
        ((tag, body),) = node.items()
        if tag == "$tensor":
            return tensors[body]
        if tag == "$float":
            if body not in ("nan", "inf", "-inf"):
                raise ValueError(f"bad float {body!r}")
            return float(body)
        if tag == "$tuple":
            if not isinstance(body, list):
                raise TypeError("$tuple holds a list")
            return tuple(_decode(v, tensors) for v in body)
        if tag == "$dict":
            if not isinstance(body, list) or not all(isinstance(p, list) and len(p) == 2 for p in body):
                raise TypeError("$dict holds [key, value] pairs")
            out = {}
            for key, value in body:
                if not isinstance(key, str | int) or isinstance(key, bool):
                    raise TypeError(f"bad key {key!r}")
                out[key] = _decode(value, tensors)
            return out
    if any(k.startswith("$") for k in node):
        raise ValueError(f"unknown tag in {sorted(node)[:3]}")
    return {k: _decode(v, tensors) for k, v in node.items()}
