"""The campaign's cases for folders from anywhere (issue: files from a collaborator or a download), by class:
crafted files, paths that lead outside, two writers of one output, kills mid-write, malformed content under every
reader, manifest fields of every kind. ``campaign.cases()`` adds them to its own.
"""

from __future__ import annotations

import json
import math
import os
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tests.reliability.campaign import (
    Case,
    Fixtures,
    _copy_raw,
    _copy_run,
    _ep,
    _manifest,
    _r,
    _set_manifest,
)

READERS: dict[str, Callable[[Path, Fixtures], list[str]]] = {  # commands that read a whole session
    "episodes": lambda d, fx: ["episodes", _r(d, fx), "--quick"],
    "label-phases": lambda d, fx: ["label-phases", _r(d, fx)],
    "build": lambda d, fx: ["build-dataset", _r(d, fx), "--out", str(d / "DS"), "--include-timeout"],
    "inspect": lambda d, fx: ["inspect", _r(d, fx), "--episode", "0", "--save", str(d / "x.rrd")],
    "report": lambda d, fx: ["report", _r(d, fx), "--out", str(d / "QA")],
    "recover": lambda d, fx: ["recover", _r(d, fx)],
}
_STATE = {"host_ns": 5, "seq": 1, "device_time_s": None, "position_ticks": [1.0, 2.0, 0.0], "busy": True}
MALFORMED = {
    "a state message without its position": ("/manipulator/left", {k: v for k, v in _STATE.items() if k != "seq"}),
    "a null position": ("/manipulator/left", _STATE | {"position_ticks": None}),
    "a string for an integer": ("/manipulator/right", _STATE | {"seq": "7"}),
    "a NaN position": ("/manipulator/left", _STATE | {"position_ticks": [math.nan, 0.0, 0.0]}),
}


class _Payload:
    """A pickle that would write a file if it were ever loaded."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.write_text, (self.marker, "code from a folder ran"))


def _pickle_checkpoint(d: Path, fx: Fixtures) -> None:
    run = _copy_run(d, fx)
    for ckpt in (run / "checkpoints").iterdir():
        for f in ckpt.glob("training_state.*"):
            f.unlink()
        (ckpt / "training_state.pt").write_bytes(pickle.dumps({"step": 2, "x": _Payload(d / "ran")}))


def _not_run(d: Path, _fx: Fixtures) -> str | None:
    return "a pickle from the folder ran" if (d / "ran").exists() else None


def _forged_tree(d: Path, fx: Fixtures) -> None:
    run = _copy_run(d, fx)
    for ckpt in (run / "checkpoints").iterdir():
        doc = json.loads((ckpt / "training_state.json").read_text())
        doc["state"]["step"] = {"$call": "os.system", "args": ["touch ran"]}
        (ckpt / "training_state.json").write_text(json.dumps(doc))


def _partial_checkpoint_only(d: Path, fx: Fixtures) -> None:
    """A kill while the first checkpoint was written: only ``step-N.partial`` holds anything."""
    run = _copy_run(d, fx)
    for ckpt in list((run / "checkpoints").iterdir()):
        os.replace(ckpt, ckpt.with_name(ckpt.name + ".partial"))


def _outside(d: Path, fx: Fixtures, how: str) -> None:
    raw = _copy_raw(d, fx)
    outside = d / "outside"
    outside.mkdir()
    (outside / "ep.mcap").write_bytes(_ep(raw, 0).read_bytes())
    data = _manifest(raw)
    if how == "link":
        _ep(raw, 0).unlink()
        _ep(raw, 0).symlink_to(outside / "ep.mcap")
    else:
        data["episodes"][0]["file"] = "../outside/ep.mcap" if how == "dotdot" else str(outside / "ep.mcap")
    data["episodes"][0]["status"] = "recording"  # recover would move an in-flight file: it must not
    _set_manifest(raw, data)


def _outside_untouched(d: Path, _fx: Fixtures) -> str | None:
    left = sorted(p.name for p in (d / "outside").iterdir())
    if left != ["ep.mcap"]:
        return f"something was written or moved outside the session: {left}"
    if (d / "RAW" / "quarantine").exists():
        return "a file outside the session reached quarantine/"
    return None


def _malformed(d: Path, fx: Fixtures, topic: str, payload: object) -> None:
    from magvla_data.record.session import Session
    from tests.synthetic import regular, write_episode

    raw = _copy_raw(d, fx)
    write_episode(Session.open(raw), "A", regular(2.0), extra_messages=[(topic, payload)])


def _field(d: Path, fx: Fixtures, changes: dict[str, object]) -> None:
    raw = _copy_raw(d, fx)
    data = _manifest(raw)
    data["episodes"][1].update(changes)
    _set_manifest(raw, data)


def _curation(d: Path, fx: Fixtures, decision: dict[str, object]) -> None:
    raw = _copy_raw(d, fx)
    entry = {"episode": 1, "at": "2026-12-21T10:00:00+0000"} | decision
    (raw / "curation.json").write_text(json.dumps({"format_version": 1, "decisions": [entry]}))


def _holder(target: str) -> Callable[[Path, Fixtures], object]:
    """Another writer holding ``target``'s output lock for the case's life."""

    def setup(d: Path, fx: Fixtures) -> object:
        from magvla_data.atomic import OutputLock

        lock = OutputLock(d / target, "magvla build-dataset")
        lock.__enter__()
        return _Release(lock)

    return setup


class _Release:
    def __init__(self, lock: Any) -> None:
        self.lock = lock

    def __del__(self) -> None:
        self.lock.__exit__(None, None, None)


def more_cases() -> list[Case]:
    c: list[Case] = []

    def add(name: str, argv: Callable[[Path, Fixtures], list[str]], expect: str, **kw: object) -> None:
        c.append(Case(name, argv, expect, **kw))  # type: ignore[arg-type]

    def train(d: Path, fx: Fixtures) -> list[str]:
        return ["train", str(fx.ds), "--out", str(d / "RUN"), "--preset", "cpu-tiny", "--steps", "2", "--resume"]

    # crafted files: nothing read from a folder runs
    add(
        "train: a pickled training state",
        train,
        "training_state.pt: a pickled training state",
        setup=_pickle_checkpoint,
        check=_not_run,
    )
    add(
        "train: a forged state tree",
        train,
        "training_state.json: damaged state tree",
        setup=_forged_tree,
        check=_not_run,
    )
    add(
        "train: only a killed checkpoint's .partial",
        train,
        "",
        code=0,
        setup=_partial_checkpoint_only,
        changes=("RUN/",),
    )

    # paths that lead outside the session, under every reader
    for how, says in (("dotdot", "leads outside"), ("absolute", "is not a plain file name"), ("link", "is a link to")):
        for reader, argv in READERS.items():
            add(
                f"{reader}: an episode file {how} outside the session",
                argv,
                says if how != "dotdot" else "is not a plain file name",
                setup=lambda d, fx, how=how: _outside(d, fx, how),
                check=_outside_untouched,
                absent=("DS", "QA", "x.rrd"),
            )

    # malformed content (every CRC fine) under every reader
    for what, (topic, payload) in MALFORMED.items():
        for reader, code, says in (
            ("episodes", 0, ""),
            ("label-phases", 0, "episode_000004.mcap: damaged, not labelled"),  # the others are labelled
            ("build", 2, "episode_000004.mcap"),
            ("report", 0, ""),
        ):
            add(
                f"{reader}: {what}",
                READERS[reader],
                says,
                code=code,
                setup=lambda d, fx, t=topic, p=payload: _malformed(d, fx, t, p),
                absent=("DS",),
                changes=("QA/",),
            )

    # manifest fields of every kind
    for field, value, says in (
        ("frames", "90", "field 'frames' must be an integer >= 0, got '90'"),
        ("index", 0, "two episodes have index 0"),
        ("task", "D", "field 'task' must be one of A, B, C"),
        ("duration_s", -1.0, "field 'duration_s' must be a number of seconds >= 0"),
        ("seed", "7", "field 'seed' must be int or null"),
        ("quarantined", "/etc/passwd", "leads outside"),
        ("extra", 1, "unknown field 'extra'"),
    ):
        for reader in ("episodes", "build"):
            add(
                f"{reader}: manifest field {field} = {value!r}",
                READERS[reader],
                says,
                setup=lambda d, fx, f=field, v=value: _field(d, fx, {f: v}),
                absent=("DS",),
            )

    # curation decisions of every kind
    for what, decision, says in (
        ("a trim whose start is past its end", {"action": "trim", "start_s": 3.0, "end_s": 1.0}, "must be 0 <= start"),
        ("a trim with one end", {"action": "trim", "start_s": 1.0}, "must be 0 <= start < end"),
        ("a reason that is a number", {"action": "reject", "reason": 7}, "'reason' text or null"),
        ("an episode index as text", {"action": "accept", "episode": "1"}, "is not an episode index"),
    ):
        for reader in ("episodes", "build"):
            add(
                f"{reader}: curation {what}",
                READERS[reader],
                says,
                setup=lambda d, fx, dec=decision: _curation(d, fx, dec),
                absent=("DS",),
            )

    # two writers of one output: the second is refused, naming the first
    for name, target, argv in (
        ("build", "DS", READERS["build"]),
        ("report", "QA", READERS["report"]),
        ("inspect --save", "x.rrd", READERS["inspect"]),
        ("train", "RUN", train),
        ("export", "OUT", lambda d, fx: ["export", str(fx.run), "--out", str(d / "OUT")]),
    ):
        add(
            f"{name}: another process writes the output",
            argv,
            "being written by magvla build-dataset (pid",
            setup=lambda d, fx, t=target: (_copy_raw(d, fx), _holder(t)(d, fx))[1],
            absent=("DS", "QA", "x.rrd", "RUN", "OUT"),
            changes=(".lock",),  # the holder's lock file, gone when it releases
        )
    return c
