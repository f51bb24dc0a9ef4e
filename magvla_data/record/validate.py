"""Every value read from a raw episode is checked against the schema it was written with (writer.JSON_SCHEMAS,
the metadata records): a message that lacks a field, holds null where a number belongs, a string for an integer
or a non-finite number is damage, named with its topic, message and field, and left out of what is read; readers
downstream (labels, datasets, inspection, reports) never see it.
"""

from __future__ import annotations

import math
from typing import Any

from magvla_data.contract import task_error
from magvla_data.record.writer import JSON_SCHEMAS, TOPIC_SCHEMAS

__all__ = ["end_problem", "message_problem", "meta_problem"]

_STATUSES = ("complete", "timeout", "aborted", "recovered", "recording")


def _type_ok(value: Any, kind: str) -> bool:
    if kind == "null":
        return value is None
    if kind == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "number":
        return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if kind == "boolean":
        return isinstance(value, bool)
    if kind == "string":
        return isinstance(value, str)
    if kind == "object":
        return isinstance(value, dict)
    if kind == "array":
        return isinstance(value, list)
    return True


def _problem(value: Any, spec: dict[str, Any], name: str) -> str | None:
    kinds = spec.get("type")
    kinds = [kinds] if isinstance(kinds, str) else list(kinds or [])
    if kinds and not any(_type_ok(value, k) for k in kinds):
        return f"field {name!r} must be {' or '.join(kinds)}, got {value!r:.40}"
    if isinstance(value, list):
        if len(value) < spec.get("minItems", 0):
            return f"field {name!r} needs at least {spec['minItems']} values, got {len(value)}"
        if len(value) > spec.get("maxItems", len(value)):
            return f"field {name!r} takes at most {spec['maxItems']} values, got {len(value)}"
        items = spec.get("items")
        if items is not None:
            for i, item in enumerate(value):
                why = _problem(item, items, f"{name}[{i}]")
                if why is not None:
                    return why
    return None


_NUMBERS = (int, float)  # exact types: a bool is no number here


def _fast_check(spec: dict[str, Any]) -> Any:
    """A quick yes/no test of one field against its schema (the common, valid case: a few type checks)."""
    kinds = spec.get("type")
    kinds = (kinds,) if isinstance(kinds, str) else tuple(kinds or ())
    if kinds == ("integer",):
        return lambda v: type(v) is int
    if kinds == ("boolean",):
        return lambda v: type(v) is bool
    if kinds == ("string",):
        return lambda v: type(v) is str
    if kinds == ("object",):
        return lambda v: type(v) is dict
    if kinds == ("number",):
        return lambda v: type(v) in _NUMBERS and math.isfinite(v)
    if kinds == ("number", "null"):
        return lambda v: v is None or (type(v) in _NUMBERS and math.isfinite(v))
    items = spec.get("items") or {}
    lo, hi = spec.get("minItems", 0), spec.get("maxItems", 1 << 30)
    if kinds == ("array",) and items.get("type") == "number":  # a vector: every element a finite number
        return lambda v: (
            type(v) is list and lo <= len(v) <= hi and all(type(x) in _NUMBERS for x in v) and math.isfinite(sum(v))
        )
    if kinds == ("array",):
        inner = _fast_check(items)
        return lambda v: type(v) is list and lo <= len(v) <= hi and all(inner(x) for x in v)
    return lambda v: False  # anything else: the full check decides


_FAST = {name: [(field, _fast_check(spec)) for field, spec in schema.items()] for name, schema in JSON_SCHEMAS.items()}
_BY_TOPIC = {topic: _FAST[name] for topic, name in TOPIC_SCHEMAS.items()}


def message_problem(topic: str, message: Any) -> str | None:
    """What is wrong with one JSON message of ``topic`` (None when it is as its schema says).

    Called for every recorded message, so the valid case is a handful of exact type checks per field; only a
    message that fails them is taken apart to say why.
    """
    checks = _BY_TOPIC.get(topic)
    if checks is None:  # a topic magvla does not know (another tool's): taken as it is
        return None
    if type(message) is dict:
        try:
            if all(check(message[name]) for name, check in checks):
                return None
        except (KeyError, TypeError, OverflowError):
            pass
    return _why(JSON_SCHEMAS[TOPIC_SCHEMAS[topic]], message)


def _why(schema: dict[str, Any], message: Any) -> str:
    if not isinstance(message, dict):
        return "not a JSON object"
    for name, spec in schema.items():
        if name not in message:
            return f"lacks field {name!r}"
        why = _problem(message[name], spec, name)
        if why is not None:
            return why
    return "not as its schema says"


def meta_problem(meta: dict[str, Any]) -> str | None:
    """What is wrong with a ``magvla.episode`` record's values that readers rely on (None when they are fine)."""
    if (why := task_error(meta.get("task"))) is not None:
        return f"field 'task' {why}"
    for name, kind in (("start_host_ns", "integer"), ("episode_index", "integer"), ("um_per_tick", "number")):
        value = meta.get(name)
        if value is not None and not _type_ok(value, kind):
            return f"field {name!r} must be {kind}, got {value!r:.40}"
    if meta.get("um_per_tick") is not None and not meta["um_per_tick"] > 0:
        return f"field 'um_per_tick' must be > 0, got {meta['um_per_tick']!r}"
    for name in ("rig_config", "clock_offsets"):
        if meta.get(name) is not None and not isinstance(meta[name], dict):
            return f"field {name!r} must be an object, got {meta[name]!r:.40}"
    return None


def end_problem(end: dict[str, Any]) -> str | None:
    """What is wrong with a ``magvla.episode_end`` record's values (None when they are fine)."""
    if end.get("status") not in _STATUSES:
        return f"field 'status' must be one of {', '.join(_STATUSES)}, got {end.get('status')!r}"
    for name in ("end_host_ns", "frames", "dropped_frames", "camera_stalls", "stalls"):
        value = end.get(name)
        if value is not None and (not _type_ok(value, "integer") or value < 0):
            return f"field {name!r} must be an integer >= 0 or null, got {value!r:.40}"
    if end.get("summary") is not None and not isinstance(end["summary"], dict):
        return f"field 'summary' must be an object or null, got {end['summary']!r:.40}"
    return None
