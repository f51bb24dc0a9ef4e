"""The fault and bad-input campaign: every command, fed what users and crashes feed it.

Each case prepares its bad input in a folder of its own, runs one ``magvla`` command and checks the promises:

- the exit code (2 for bad input, as documented; 0 where the command must cope, e.g. recovering damage);
- one line on stderr, ``magvla: error: ...``, naming the file or option (a given substring), and no traceback;
- nothing partial: no new output where the command failed (the paths a case names), no temp, ``.partial-`` or
  ``.old-`` leftovers anywhere in the case's folder;
- nothing lost: the sha256 of every file that existed before (the case's folder and the shared fixtures) is the
  same after.

``tests/reliability/test_campaign.py`` runs it in-process in CI (100 % clean or it fails);
``python -m tests.reliability.campaign`` runs every case as a real ``magvla`` process and prints ``N clean / N total``.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE_RIG = ROOT / "docs" / "examples" / "rig.yaml"


@dataclass
class Fixtures:
    """Shared inputs (never modified by a case): a labelled session, its dataset and a trained run."""

    raw: Path
    ds: Path
    run: Path


@dataclass
class Case:
    """One bad input or fault.

    Args:
        name: What is tried.
        argv: The command line, built from the case's folder and the fixtures.
        expect: Substring of the one stderr line (for exit code 0: of stderr, or "" for silence).
        code: Expected exit code.
        setup: Prepares the bad input in the case's folder; may return objects to keep alive (locks).
        absent: Paths (relative to the case folder) that must not exist afterwards.
        check: Extra check after the run (case folder, fixtures) -> problem or None.
        changes: Path fragments of files the command is meant to change or move (its ``check`` verifies them).
    """

    name: str
    argv: Callable[[Path, Fixtures], list[str]]
    expect: str
    code: int = 2
    setup: Callable[[Path, Fixtures], object] | None = None
    absent: tuple[str, ...] = ()
    check: Callable[[Path, Fixtures], str | None] | None = None
    changes: tuple[str, ...] = ()


@dataclass
class Outcome:
    case: str
    clean: bool
    problems: list[str] = field(default_factory=list)
    code: int | None = None
    stderr: str = ""


# -- helpers that make bad inputs ------------------------------------------------------------------------------
def _copy_raw(d: Path, fx: Fixtures) -> Path:
    raw = d / "RAW"
    shutil.copytree(fx.raw, raw, ignore=shutil.ignore_patterns(".magvla.lock"))
    return raw


def _flip(path: Path, at: float = 0.5, n: int = 1) -> None:
    data = bytearray(path.read_bytes())
    i = int(len(data) * at)
    for k in range(n):
        data[i + k] ^= 0x10
    path.write_bytes(bytes(data))


def _hardware_session(root: Path) -> None:
    from magvla_data.record.session import Session

    Session.open(root, backend="hardware").close()


def _rig(d: Path, old: str, new: str) -> Path:
    text = EXAMPLE_RIG.read_text()
    assert old in text, old
    path = d / "rig.yaml"
    path.write_text(text.replace(old, new, 1))
    return path


def _lock(root: Path) -> object:
    from magvla_data.record.lock import SessionLock

    return SessionLock.acquire(root, "magvla record")


def _manifest(raw: Path) -> dict:
    return json.loads((raw / "session.json").read_text())


def _set_manifest(raw: Path, data: dict) -> None:
    (raw / "session.json").write_text(json.dumps(data))


def _copy_run(d: Path, fx: Fixtures) -> Path:
    run = d / "RUN"
    shutil.copytree(fx.run, run)
    return run


def _cut(path: Path, fraction: float) -> None:
    path.write_bytes(path.read_bytes()[: int(path.stat().st_size * fraction)])


def _ep(raw: Path, i: int = 0) -> Path:
    return raw / f"episode_{i:06d}.mcap"


def _override(d: Path, fx: Fixtures, content: str | None, directory: bool = False) -> None:
    raw = _copy_raw(d, fx)
    target = _ep(raw, 1).with_suffix(".labels.override.json")
    if directory:
        target.mkdir()
    else:
        target.write_text(content or "")


def _rebuilt(d: Path, fx: Fixtures) -> str | None:
    """The manifest rebuilt from the episode files lists what the original did; the damaged one is in quarantine."""
    raw = d / "RAW"
    if not (raw / "quarantine" / "session.json").is_file():
        return "the damaged manifest was not kept in quarantine/"
    keys = ("index", "file", "task", "seed", "status", "frames")
    got = [{k: e[k] for k in keys} for e in _manifest(raw)["episodes"]]
    want = [{k: e[k] for k in keys} for e in _manifest(fx.raw)["episodes"]]
    return None if got == want else f"rebuilt manifest differs: {got} != {want}"


def _quarantined(d: Path, _fx: Fixtures) -> str | None:
    entry = _manifest(d / "RAW")["episodes"][-1]
    kept = d / "RAW" / (entry.get("quarantined") or "missing")
    if entry["status"] != "aborted" or not kept.is_file() or kept.read_bytes() != b"garbage" * 1000:
        return f"unreadable in-flight file not kept byte for byte: {entry}"
    return None


def _inflight_garbage(d: Path, fx: Fixtures) -> None:
    raw = _copy_raw(d, fx)
    data = _manifest(raw)
    n = len(data["episodes"])
    data["episodes"].append(dict(data["episodes"][0], index=n, file=f"episode_{n:06d}.mcap", status="recording"))
    _set_manifest(raw, data)
    _ep(raw, n).write_bytes(b"garbage" * 1000)


def _dead_partial(d: Path, _fx: Fixtures) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    from magvla_data.atomic import temp_name

    stale = temp_name(d / "DS", f"partial-{int(dead.stdout)}")
    stale.mkdir()
    (stale / "junk").write_text("left by a killed build")


def _no_stale(d: Path, _fx: Fixtures) -> str | None:
    left = [p.name for p in d.iterdir() if ".partial-" in p.name]
    return f"stale partial folders left: {left}" if left else None


def _rrd_written(d: Path, _fx: Fixtures) -> str | None:
    return None if (d / "x.rrd").is_file() else "no .rrd written for a damaged-but-readable episode"


def _r(d: Path, fx: Fixtures) -> str:
    return str(d / "RAW")


# -- the cases ---------------------------------------------------------------------------------------------------
def cases() -> list[Case]:
    c: list[Case] = []

    def add(name: str, argv: Callable[[Path, Fixtures], list[str]], expect: str, **kw: object) -> None:
        c.append(Case(name, argv, expect, **kw))  # type: ignore[arg-type]

    new = ("NEW",)
    # the command line itself
    add("unknown command", lambda d, fx: ["recordx"], "No such command 'recordx'")
    add("unknown option", lambda d, fx: ["record", "--out", str(d / "NEW"), "--bogus"], "No such option: --bogus")
    add("bad choice", lambda d, fx: ["record", "--out", str(d / "NEW"), "--backend", "robot"], "'sim', 'hardware'")
    add("not an integer", lambda d, fx: ["record", "--out", str(d / "NEW"), "--episodes", "abc"], "--episodes")
    add("missing required option", lambda d, fx: ["record"], "--out")
    add("option without value", lambda d, fx: ["record", "--out"], "--out")
    # record
    rec = ["record", "--max-duration", "1"]
    add(
        "record: task Z",
        lambda d, fx: [*rec, "--out", str(d / "NEW"), "--task", "Z"],
        "task must be one of A, B, C, got 'Z'",
        absent=new,
    )
    add("record: 0 episodes", lambda d, fx: [*rec, "--out", str(d / "NEW"), "--episodes", "0"], ">= 1", absent=new)
    for bad in ("nan", "inf", "-1", "0"):
        add(
            f"record: --max-duration {bad}",
            lambda d, fx, bad=bad: ["record", "--out", str(d / "NEW"), "--max-duration", bad],
            "--max-duration must be a finite number",
            absent=new,
        )
    add("record: jpeg 0", lambda d, fx: [*rec, "--out", str(d / "NEW"), "--jpeg-quality", "0"], "1..100", absent=new)
    add(
        "record: jpeg 101",
        lambda d, fx: [*rec, "--out", str(d / "NEW"), "--jpeg-quality", "101"],
        "1..100",
        absent=new,
    )
    add(
        "record: unknown style",
        lambda d, fx: [*rec, "--out", str(d / "NEW"), "--style", "lazy"],
        "unknown operator style 'lazy'",
        absent=new,
    )
    for fault, msg in (
        ("meteor@1", "unknown fault"),
        ("camera_stall@nan", "finite number"),
        ("manipulator_lost@1:5", "arm must be 0"),
        ("disk_full@x", "--inject-fault"),
        ("haptic_lost@1/-1", "episode must be >= 0"),
    ):
        add(
            f"record: fault {fault}",
            lambda d, fx, fault=fault: [*rec, "--out", str(d / "NEW"), "--inject-fault", fault],
            msg,
            absent=new,
        )
    add(
        "record: --out is a file",
        lambda d, fx: [*rec, "--out", str(d / "file.txt")],
        "is a file",
        setup=lambda d, fx: (d / "file.txt").write_text("notes"),
    )
    add(
        "record: foreign folder",
        lambda d, fx: [*rec, "--out", str(d / "mine")],
        "has no session.json",
        setup=lambda d, fx: (d / "mine").mkdir() or (d / "mine" / "notes.txt").write_text("x"),
    )
    add(
        "record: into a live session",
        lambda d, fx: [*rec, "--out", _r(d, fx)],
        "in use by magvla record (pid",
        setup=lambda d, fx: _lock(_copy_raw(d, fx)),
    )
    add(
        "record: damaged manifest",
        lambda d, fx: [*rec, "--out", _r(d, fx)],
        "session.json: not a valid session manifest",
        setup=lambda d, fx: (_copy_raw(d, fx) / "session.json").write_text("{}"),
    )
    add(
        "record: hardware without config",
        lambda d, fx: ["record", "--backend", "hardware", "--out", str(d / "NEW")],
        "needs --config",
        absent=new,
    )
    hw = ["record", "--backend", "hardware", "--out"]
    add(
        "record: missing rig config",
        lambda d, fx: [*hw, str(d / "NEW"), "--config", str(d / "no.yaml")],
        "no such rig config",
        absent=new,
    )
    for old, bad, msg in (
        ("control_hz: 120", "control_hz: fast", "control_hz: expected a number, got 'fast'"),
        ("group: 0", "group: abc", "sensapex.group: expected an integer"),
        ("control_hz: 120", "control_hz: .inf", "control_hz: expected a number"),
        ("device_id: 2", "device_id: 1", "different device ids"),
        ("fourcc: MJPG", "fourcc: [1, 2]", "camera: fourcc: expected a string"),
        ("  left: {name: Left Touch}", "  left: {name: 3}", "haptics.left: name: expected a string"),
        ("um_per_tick: 1.0", "um_per_tick: yes", "um_per_tick: expected a number, got True"),
        ("um_per_tick: 1.0", "um_per_tick: [unclosed", "not valid YAML"),
    ):
        add(
            f"record: rig.yaml {bad}",
            lambda d, fx, old=old, bad=bad: [*hw, str(d / "NEW"), "--config", str(_rig(d, old, bad))],
            msg,
            absent=new,
        )
    add(
        "record: rig config .json",
        lambda d, fx: [*hw, str(d / "NEW"), "--config", str(d / "rig.json")],
        ".yaml, .yml or .toml",
        setup=lambda d, fx: (d / "rig.json").write_text("{}"),
        absent=new,
    )
    # recover
    add("recover: nothing there", lambda d, fx: ["recover", str(d / "none")], "no recording session here")
    add(
        "recover: a live session",
        lambda d, fx: ["recover", _r(d, fx)],
        "in use by magvla record (pid",
        setup=lambda d, fx: _lock(_copy_raw(d, fx)),
    )
    for what, bad in (
        ("not JSON", "{not json"),
        ("unknown status", "STATUS"),
        ("of the wrong shape", '{"episodes": 3, "backend": "sim"}'),
    ):

        def damage(d: Path, fx: Fixtures, bad: str = bad) -> None:
            raw = _copy_raw(d, fx)
            if bad == "STATUS":
                episodes = [dict(_manifest(fx.raw)["episodes"][0], status="great")]
                _set_manifest(raw, {**_manifest(fx.raw), "episodes": episodes})
            else:
                (raw / "session.json").write_text(bad)

        add(  # a reader names it and says how to mend it
            f"episodes: manifest {what}",
            lambda d, fx: ["episodes", _r(d, fx), "--quick"],
            "magvla recover rebuilds it" if what != "unknown status" else "field 'status' must be one of",
            setup=damage,
        )
        add(  # recover rebuilds it from the episode files, keeping the damaged one's bytes
            f"recover: manifest {what} is rebuilt",
            lambda d, fx: ["recover", _r(d, fx)],
            "",
            code=0,
            setup=damage,
            check=_rebuilt,
            changes=("RAW/session.json", "RAW/quarantine/session.json"),
        )
    add(
        "recover: unreadable in-flight file is kept",
        lambda d, fx: ["recover", _r(d, fx)],
        "",
        code=0,
        setup=_inflight_garbage,
        check=_quarantined,
        changes=("RAW/session.json", "RAW/episode_000004.mcap"),
    )
    # label-phases
    add("label-phases: no such path", lambda d, fx: ["label-phases", str(d / "none")], "not a recording session")
    add(
        "label-phases: a text file",
        lambda d, fx: ["label-phases", str(d / "a.txt")],
        "a.txt: not a recording session folder",
        setup=lambda d, fx: (d / "a.txt").write_text("x"),
    )
    add(
        "label-phases: a live session",
        lambda d, fx: ["label-phases", _r(d, fx)],
        "in use by magvla record (pid",
        setup=lambda d, fx: _lock(_copy_raw(d, fx)),
    )
    add(
        "label-phases: a damaged episode alone",
        lambda d, fx: ["label-phases", str(_ep(d / "RAW"))],
        "episode_000000.mcap: damaged, every episode is",
        setup=lambda d, fx: _flip(_ep(_copy_raw(d, fx))),
    )
    add(
        "label-phases: an episode not in the manifest",
        lambda d, fx: ["label-phases", str(_ep(d / "RAW", 9))],
        "not in its session.json",
        setup=lambda d, fx: shutil.copy(_ep(fx.raw), _ep(_copy_raw(d, fx), 9)),
    )
    for name, content, msg in (
        ("non-monotonic", '{"ranges": [[50, -1, 1], [0, 49, 0]]}', "overlaps or comes before"),
        ("going back", '{"ranges": [[0, 20, 1], [21, -1, 0]]}', "go back from transport to approach"),
        ("booleans", '{"ranges": [[0, -1, true]]}', "is not three integers"),
        ("not JSON", "{ranges", "not valid JSON"),
        ("no ranges", '{"range": []}', 'non-empty list under "ranges"'),
    ):
        add(
            f"label-phases: override {name}",
            lambda d, fx: ["label-phases", _r(d, fx)],
            msg,
            setup=lambda d, fx, content=content: _override(d, fx, content),
        )
    add(
        "label-phases: override is a directory",
        lambda d, fx: ["label-phases", _r(d, fx)],
        "labels.override.json: not a file",
        setup=lambda d, fx: _override(d, fx, None, directory=True),
    )
    # build-dataset
    bd = ["build-dataset"]
    add(
        "build: --train-only names no session given",
        lambda d, fx: [*bd, str(fx.raw), "--out", str(d / "DS"), "--train-only", "OTHER"],
        "--train-only: 'OTHER' matches none of the sessions given",
        absent=("DS",),
    )
    add(
        "build: no such session",
        lambda d, fx: [*bd, str(d / "none"), "--out", str(d / "DS")],
        "no recording session here",
        absent=("DS",),
    )
    for split, msg in (("1:2", "--split"), ("0:0:0", "--split"), ("a:b:c", "--split"), ("-1:1:1", "--split")):
        add(
            f"build: --split {split}",
            lambda d, fx, split=split: [*bd, str(fx.raw), "--out", str(d / "DS"), "--split", split],
            msg,
            absent=("DS",),
        )
    add(
        "build: --vcodec",
        lambda d, fx: [*bd, str(fx.raw), "--out", str(d / "DS"), "--vcodec", "mpeg1"],
        "--vcodec must be one of",
        absent=("DS",),
    )
    add(
        "build: --holdout-prompts 99",
        lambda d, fx: [*bd, str(fx.raw), "--out", str(d / "DS"), "--holdout-prompts", "99", "--include-timeout"],
        "holdout",
        absent=("DS",),
    )
    add(
        "build: out exists",
        lambda d, fx: [*bd, str(fx.raw), "--out", str(d / "DS"), "--include-timeout"],
        "already exists; pass --overwrite",
        setup=lambda d, fx: (d / "DS").mkdir() or (d / "DS" / "keep.txt").write_text("mine"),
    )
    add(
        "build: --overwrite onto a file",
        lambda d, fx: [*bd, str(fx.raw), "--out", str(d / "DS"), "--overwrite", "--include-timeout"],
        "is a file; --overwrite replaces only a dataset folder",
        setup=lambda d, fx: (d / "DS").write_text("mine"),
    )
    add(
        "build: --overwrite onto my folder",
        lambda d, fx: [*bd, str(fx.raw), "--out", str(d / "home"), "--overwrite", "--include-timeout"],
        "not a magvla dataset (no split.json)",
        setup=lambda d, fx: (d / "home").mkdir() or (d / "home" / "thesis.tex").write_text("years of work"),
    )
    add(
        "build: out's parent missing",
        lambda d, fx: [*bd, str(fx.raw), "--out", str(d / "a" / "b" / "DS")],
        "directory does not exist",
        absent=("a",),
    )
    add(
        "build: only timeouts",
        lambda d, fx: [*bd, str(fx.raw), "--out", str(d / "DS")],
        "0 usable episode(s)",
        absent=("DS",),
    )
    inc = ["--out", "DS", "--include-timeout"]

    def build(d: Path, fx: Fixtures) -> list[str]:
        return [*bd, str(d / "RAW"), "--out", str(d / "DS"), *inc[2:]]

    add(
        "build: labels sidecar {}",
        build,
        "labels.json: damaged labels",
        setup=lambda d, fx: _ep(_copy_raw(d, fx), 1).with_suffix(".labels.json").write_text("{}"),
        absent=("DS",),
    )
    add(
        "build: labels for another frame count",
        build,
        "labels for",
        setup=lambda d, fx: _ep(_copy_raw(d, fx), 1).with_suffix(".labels.json").write_text('{"labels": [0, 1]}'),
        absent=("DS",),
    )
    add(
        "build: unlabelled episode",
        build,
        "no phase labels (run magvla label-phases first)",
        setup=lambda d, fx: _ep(_copy_raw(d, fx), 2).with_suffix(".labels.json").unlink(),
        absent=("DS",),
    )
    add("build: one flipped bit", build, "damaged", setup=lambda d, fx: _flip(_ep(_copy_raw(d, fx), 1)), absent=("DS",))
    add(
        "build: 64 flipped bytes",
        build,
        "--skip-damaged",
        setup=lambda d, fx: _flip(_ep(_copy_raw(d, fx), 2), 0.3, 64),
        absent=("DS",),
    )
    add(
        "build: cut to 10 %",
        build,
        "cut short",
        setup=lambda d, fx: _cut(_ep(_copy_raw(d, fx), 3), 0.1),
        absent=("DS",),
    )
    add(
        "build: episode file deleted",
        build,
        "episode_000001.mcap: missing",
        setup=lambda d, fx: _ep(_copy_raw(d, fx), 1).unlink(),
        absent=("DS",),
    )
    add(
        "build: manifest frame count wrong",
        build,
        "the manifest says",
        setup=lambda d, fx: _set_manifest(
            _copy_raw(d, fx),
            {**_manifest(fx.raw), "episodes": [dict(e, frames=e["frames"] + 5) for e in _manifest(fx.raw)["episodes"]]},
        ),
        absent=("DS",),
    )
    add(
        "build: a killed build's partial folder is cleaned by the next build",
        lambda d, fx: [*bd, str(fx.raw), "--out", str(d / "DS"), "--include-timeout"],
        "",
        code=0,
        setup=_dead_partial,
        check=_no_stale,
        changes=(".DS.partial-",),
    )
    # inspect
    add("inspect: no output chosen", lambda d, fx: ["inspect", str(fx.raw)], "choose exactly one of")
    add(
        "inspect: --save not .rrd",
        lambda d, fx: ["inspect", str(fx.raw), "--save", str(d / "x.txt")],
        "end in .rrd",
        absent=("x.txt",),
    )
    add(
        "inspect: --save dir missing",
        lambda d, fx: ["inspect", str(fx.raw), "--save", str(d / "no" / "x.rrd")],
        "directory does not exist",
        absent=("no",),
    )
    add(
        "inspect: --save is a directory",
        lambda d, fx: ["inspect", str(fx.raw), "--save", str(d / "x.rrd")],
        "is a directory",
        setup=lambda d, fx: (d / "x.rrd").mkdir(),
    )
    add(
        "inspect: no such episode",
        lambda d, fx: ["inspect", str(fx.raw), "--episode", "99", "--save", str(d / "x.rrd")],
        "no episode 99",
        absent=("x.rrd",),
    )
    add(
        "inspect: not a session",
        lambda d, fx: ["inspect", str(d), "--save", str(d / "x.rrd")],
        "not a raw session",
        absent=("x.rrd",),
    )
    add(
        "inspect: a dataset root",
        lambda d, fx: ["inspect", str(fx.ds), "--save", str(d / "x.rrd")],
        "point at one split",
        absent=("x.rrd",),
    )
    add(
        "inspect: dataset episode 99",
        lambda d, fx: ["inspect", str(fx.ds / "test"), "--episode", "99", "--save", str(d / "x.rrd")],
        "no episode 99",
        absent=("x.rrd",),
    )
    add(
        "inspect: episode file deleted",
        lambda d, fx: ["inspect", _r(d, fx), "--episode", "1", "--save", str(d / "x.rrd")],
        "missing (the manifest lists episode 1",
        setup=lambda d, fx: _ep(_copy_raw(d, fx), 1).unlink(),
        absent=("x.rrd",),
    )
    add(
        "inspect: --spawn without a display",
        lambda d, fx: ["inspect", str(fx.raw), "--spawn"],
        "--spawn needs a display",
    )
    add(
        "inspect: a damaged episode is shown and named",
        lambda d, fx: ["inspect", _r(d, fx), "--episode", "1", "--save", str(d / "x.rrd")],
        "damaged",
        code=0,
        setup=lambda d, fx: _flip(_ep(_copy_raw(d, fx), 1)),
        check=_rrd_written,
    )
    # train
    tr = ["train"]
    add(
        "train: no dataset",
        lambda d, fx: [*tr, str(d / "none"), "--out", str(d / "RUN")],
        "no train split",
        absent=("RUN",),
    )
    add(
        "train: unknown preset",
        lambda d, fx: [*tr, str(fx.ds), "--out", str(d / "RUN"), "--preset", "gpt"],
        "preset",
        absent=("RUN",),
    )
    add(
        "train: unknown head",
        lambda d, fx: [*tr, str(fx.ds), "--out", str(d / "RUN"), "--head", "lstm"],
        "--head must be one of act, mlp, diffusion, flow, got 'lstm'",
        absent=("RUN",),
    )
    add(
        "train: run exists",
        lambda d, fx: [*tr, str(fx.ds), "--out", str(d / "RUN"), "--preset", "cpu-tiny"],
        "already exists and is not empty",
        setup=lambda d, fx: (d / "RUN").mkdir() or (d / "RUN" / "notes.txt").write_text("x"),
    )
    add(
        "train: batch not a multiple",
        lambda d, fx: [
            *tr,
            str(fx.ds),
            "--out",
            str(d / "RUN"),
            "--preset",
            "cpu-tiny",
            "--batch-size",
            "5",
            "--micro-batch",
            "2",
        ],
        "must be a multiple of --micro-batch",
        absent=("RUN",),
    )
    for opt, val in (("--steps", "0"), ("--lr", "nan"), ("--image-size", "100"), ("--batch-size", "0")):
        add(
            f"train: {opt} {val}",
            lambda d, fx, opt=opt, val=val: [
                *tr,
                str(fx.ds),
                "--out",
                str(d / "RUN"),
                "--preset",
                "cpu-tiny",
                opt,
                val,
            ],
            opt,  # the refusal names the option
            absent=("RUN",),
        )
    # evaluate / replay / rollout
    add("evaluate: no run", lambda d, fx: ["evaluate", str(d / "none"), "--dataset", str(fx.ds / "test")], "not a")
    add(
        "evaluate: not a split", lambda d, fx: ["evaluate", str(fx.run), "--dataset", str(fx.ds)], "not a dataset split"
    )
    add(
        "evaluate: heads cut short",
        lambda d, fx: ["evaluate", str(d / "RUN"), "--dataset", str(fx.ds / "test")],
        "heads.safetensors: damaged or cut short",
        setup=lambda d, fx: _cut(_copy_run(d, fx) / "policy" / "heads.safetensors", 0.5),
    )
    add(
        "evaluate: stats.json missing",
        lambda d, fx: ["evaluate", str(d / "RUN"), "--dataset", str(fx.ds / "test")],
        "stats.json: missing or damaged",
        setup=lambda d, fx: (_copy_run(d, fx) / "policy" / "stats.json").unlink(),
    )
    add(
        "evaluate: config.json damaged",
        lambda d, fx: ["evaluate", str(d / "RUN"), "--dataset", str(fx.ds / "test")],
        "config.json: not a valid policy config",
        setup=lambda d, fx: (_copy_run(d, fx) / "policy" / "config.json").write_text("{"),
    )
    add(
        "replay: no such episode",
        lambda d, fx: ["replay", str(fx.run), "--dataset", str(fx.ds / "test"), "--episode", "99"],
        "99",
    )
    add(
        "replay: --save not .rrd",
        lambda d, fx: ["replay", str(fx.run), "--dataset", str(fx.ds / "test"), "--save", str(d / "x.mp4")],
        "end in .rrd",
        absent=("x.mp4",),
    )
    add(
        "replay: frame cache cut short is rebuilt",
        lambda d, fx: ["replay", str(fx.run), "--dataset", str(d / "DS" / "test"), "--json"],
        "",
        code=0,
        setup=lambda d, fx: _cut_cache(d, fx),
    )
    ro = ["rollout"]
    add("rollout: task Z", lambda d, fx: [*ro, str(fx.run), "--task", "Z"], "--task must be one of A, B, C, got 'Z'")
    add("rollout: 0 trials", lambda d, fx: [*ro, str(fx.run), "--trials", "0"], "trials")
    add(
        "rollout: --max-duration nan", lambda d, fx: [*ro, str(fx.run), "--trials", "1", "--max-duration", "nan"], "max"
    )
    add("rollout: hardware without config", lambda d, fx: [*ro, str(fx.run), "--backend", "hardware"], "--config")
    add("rollout: negative latency", lambda d, fx: [*ro, str(fx.run), "--latency-ms", "-1"], "--latency-ms")
    add("rollout: latency nan", lambda d, fx: [*ro, str(fx.run), "--latency-ms", "nan"], "--latency-ms")
    add("rollout: JPEG quality 101", lambda d, fx: [*ro, str(fx.run), "--jpeg-quality", "101"], "--jpeg-quality")
    add(
        "rollout: --no-ensemble with --execution chunk",
        lambda d, fx: [*ro, str(fx.run), "--no-ensemble", "--execution", "chunk"],
        "contradict",
    )
    add(
        "rollout: latency on the rig",
        lambda d, fx: [*ro, str(fx.run), "--backend", "hardware", "--latency-ms", "100"],
        "the latency is real",
    )
    add("rollout: no run", lambda d, fx: [*ro, str(d / "none"), "--trials", "1"], "not a")
    add(
        "rollout: corrections on the evaluation layouts",
        lambda d, fx: [*ro, str(fx.run), "--corrections", str(d / "RAW2"), "--first-seed", "10000"],
        "are the evaluation's",
        absent=("RAW2",),
    )
    add(
        "rollout: corrections --stall 0",
        lambda d, fx: [*ro, str(fx.run), "--corrections", str(d / "RAW2"), "--stall", "0"],
        "stall_s must be a finite number > 0",
        absent=("RAW2",),
    )
    add(
        "rollout: corrections into a file",
        lambda d, fx: [*ro, str(fx.run), "--trials", "1", "--corrections", str(d / "notes.txt")],
        "is a file",
        setup=lambda d, fx: (d / "notes.txt").write_text("x"),
    )
    add(
        "rollout: sim corrections into a hardware session",
        lambda d, fx: [*ro, str(fx.run), "--trials", "1", "--corrections", str(d / "HW")],
        "a hardware session",
        setup=lambda d, fx: _hardware_session(d / "HW"),
    )
    add(
        "rollout: rig corrections into a sim session",
        lambda d, fx: [
            *ro,
            str(fx.run),
            "--backend",
            "hardware",
            "--config",
            str(EXAMPLE_RIG),
            "--corrections",
            str(d / "RAW"),
        ],  # fmt: skip
        "corrections on the rig go into a hardware session",
        setup=_copy_raw,
    )
    # rig check, export
    add("rig check: no config", lambda d, fx: ["rig", "check", "--config", str(d / "none.yaml")], "no such rig config")
    add(
        "rig check: --seconds nan",
        lambda d, fx: ["rig", "check", "--config", str(EXAMPLE_RIG), "--seconds", "nan"],
        "--seconds must be in (0, 600]",
    )
    add(
        "rig check: a bad field",
        lambda d, fx: ["rig", "check", "--config", str(_rig(d, "control_hz: 120", "control_hz: []"))],
        "control_hz: expected a number",
    )
    add(
        "export: no run",
        lambda d, fx: ["export", str(d / "none"), "--out", str(d / "OUT")],
        "not a training run",
        absent=("OUT",),
    )
    add(
        "export: out exists",
        lambda d, fx: ["export", str(fx.run), "--out", str(d / "OUT")],
        "already exists",
        setup=lambda d, fx: (d / "OUT").mkdir(),
    )
    add(
        "export: --merged of a tiny backbone",
        lambda d, fx: ["export", str(fx.run), "--out", str(d / "OUT"), "--merged"],
        "--merged needs a policy with LoRA on a hub backbone",
        absent=("OUT",),
    )
    add(
        "export: heads cut short",
        lambda d, fx: ["export", str(d / "RUN"), "--out", str(d / "OUT")],
        "heads.safetensors: damaged or cut short",
        setup=lambda d, fx: _cut(_copy_run(d, fx) / "policy" / "heads.safetensors", 0.5),
        absent=("OUT",),
    )
    # sim preview, demo
    sp = ["sim", "preview", "--max-duration", "1"]
    add("sim preview: task Z", lambda d, fx: [*sp, "--task", "Z", "--out", str(d / "p.mp4")], "task", absent=("p.mp4",))
    add(
        "sim preview: style",
        lambda d, fx: [*sp, "--style", "lazy", "--out", str(d / "p.mp4")],
        "lazy",
        absent=("p.mp4",),
    )
    add(
        "sim preview: --max-duration nan",
        lambda d, fx: ["sim", "preview", "--max-duration", "nan", "--out", str(d / "p.mp4")],
        "max",
        absent=("p.mp4",),
    )
    add("sim preview: unwritable", lambda d, fx: [*sp, "--out", str(d / "no" / "p.mp4")], "no", absent=("no",))
    add(
        "demo: --overwrite onto a session",
        lambda d, fx: ["demo", "--out", _r(d, fx), "--overwrite", "--quick"],
        "not a magvla demo output",
        setup=lambda d, fx: _copy_raw(d, fx),
    )
    add(
        "demo: --out is a file",
        lambda d, fx: ["demo", "--out", str(d / "f"), "--quick"],
        "is a file",
        setup=lambda d, fx: (d / "f").write_text("x"),
    )
    from tests.reliability.anywhere import more_cases

    return c + more_cases()


def _cut_cache(d: Path, fx: Fixtures) -> None:
    shutil.copytree(fx.ds, d / "DS", ignore=shutil.ignore_patterns(".magvla_cache"))
    cache = d / "DS" / ".magvla_cache" / "test"
    cache.mkdir(parents=True)
    src = (
        next((fx.ds / ".magvla_cache" / "test").glob("frames_*.npy"), None)
        if (fx.ds / ".magvla_cache" / "test").is_dir()
        else None
    )
    if src is None:
        return
    shutil.copy(src.with_suffix(".json"), cache / src.with_suffix(".json").name)
    (cache / src.name).write_bytes(src.read_bytes()[: src.stat().st_size // 3])


# -- running -----------------------------------------------------------------------------------------------------
LEFTOVER_MARKS = (".partial-", ".old-", ".tmp", ".recovering")


_HASHED: dict[tuple[str, int, int, int], str] = {}  # (path, inode, size, mtime_ns) -> sha256, over the campaign


def _digest(p: Path) -> str:
    """``p``'s sha256, hashed again only when its inode, size or modification time changed (a command that writes
    a file changes them): the shared fixtures, which every case reads, are hashed once, not twice a case."""
    st = p.stat()
    key = (str(p), st.st_ino, st.st_size, st.st_mtime_ns)
    if key not in _HASHED:
        _HASHED[key] = hashlib.sha256(p.read_bytes()).hexdigest()
    return _HASHED[key]


def _digests(*roots: Path) -> dict[str, str]:
    out = {}
    for root in roots:
        if root.is_file():
            out[str(root)] = _digest(root)
        elif root.is_dir():
            for p in root.rglob("*"):
                if p.is_file() and ".magvla_cache" not in p.parts and p.name != ".magvla.lock":
                    out[str(p)] = _digest(p)
    return out


def run_in_process(argv: list[str]) -> tuple[int, str, str]:
    from cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # a command that exits by itself
            code = exc.code if isinstance(exc.code, int) else 1
        except BaseException as exc:  # noqa: BLE001 - an escaped exception is a finding, not a crash of the campaign
            import traceback

            traceback.print_exc(file=err)
            code = -1 if not isinstance(exc, KeyboardInterrupt) else 130
    return code, out.getvalue(), err.getvalue()


def _stand_in_libum() -> None:
    """Never the real libum, in this process or the ones it starts: it broadcasts UDP to 169.254/16."""
    from tests.stubs import build

    os.environ["MAGVLA_LIBUM"] = str(build("libum"))


def run_subprocess(argv: list[str]) -> tuple[int, str, str]:
    _stand_in_libum()
    env = dict(os.environ, PYTHONPATH=str(ROOT), DISPLAY="", WAYLAND_DISPLAY="")
    done = subprocess.run(
        [sys.executable, "-m", "cli.main", *argv],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        stdin=subprocess.DEVNULL,
    )
    return done.returncode, done.stdout, done.stderr


def run_case(case: Case, fx: Fixtures, work: Path, runner: Callable[[list[str]], tuple[int, str, str]]) -> Outcome:
    d = Path(tempfile.mkdtemp(prefix="case-", dir=work))
    keep = case.setup(d, fx) if case.setup else None
    before = _digests(d, fx.raw, fx.ds, fx.run)
    argv = case.argv(d, fx)
    entries_before = {p.name for p in d.iterdir()}
    code, _stdout, stderr = runner(argv)
    del keep  # releases a lock a case held
    problems = []
    lines = [line for line in stderr.splitlines() if line.strip()]
    if code != case.code:
        problems.append(f"exit code {code}, expected {case.code}")
    if "Traceback" in stderr or "Traceback" in _stdout:
        problems.append("traceback")
    if case.code != 0:
        if len(lines) != 1:
            problems.append(f"{len(lines)} stderr lines, expected 1")
        elif not lines[0].startswith("magvla: error: "):
            problems.append("stderr line is not 'magvla: error: ...'")
        if case.expect not in stderr:
            problems.append(f"message lacks {case.expect!r}")
    elif case.expect and case.expect not in stderr:
        problems.append(f"stderr lacks {case.expect!r}")
    for rel in case.absent:
        if (d / rel).exists():
            problems.append(f"partial output left: {rel}")
    leftovers = [str(p.relative_to(d)) for p in d.rglob("*") if any(m in p.name for m in LEFTOVER_MARKS)]
    if leftovers:
        problems.append(f"temp leftovers: {leftovers}")
    if case.code != 0:
        created = {p.name for p in d.iterdir()} - entries_before
        if created:
            problems.append(f"created after a refusal: {sorted(created)}")
    after = _digests(*[Path(p) for p in before])
    changed = sorted(p for p, h in before.items() if after.get(p) != h and not any(c in p for c in case.changes))
    if changed:
        problems.append(f"data changed or lost: {changed[:3]}")
    if case.check is not None:
        extra = case.check(d, fx)
        if extra:
            problems.append(extra)
    shutil.rmtree(d, ignore_errors=True)
    return Outcome(case.name, not problems, problems, code, "\n".join(lines[:3]))


def run_campaign(fx: Fixtures, work: Path, runner: Callable[[list[str]], tuple[int, str, str]]) -> list[Outcome]:
    return [run_case(case, fx, work, runner) for case in cases()]


def make_fixtures(work: Path) -> Fixtures:
    """A labelled simulated session (4 short episodes), its dataset and a tiny trained run."""
    from dataclasses import replace

    from magvla_data.dataset.build import BuildConfig, build_dataset
    from magvla_model.presets import get_preset
    from magvla_model.train import train
    from tests.synthetic import FAST_VIDEO, record_labelled_session

    raw = record_labelled_session(work / "fixtures" / "RAW", max_duration_s=4.0)
    ds = work / "fixtures" / "DS"
    build_dataset([raw], ds, BuildConfig(seed=0, include_timeout=True, **FAST_VIDEO))
    preset = get_preset("cpu-tiny")
    run = work / "fixtures" / "RUN"
    cfg = replace(preset.train, steps=2, batch_size=4, micro_batch=4, eval_every=2, save_every=2, val_samples=8)
    train(ds, run, preset.policy, cfg, preset="cpu-tiny")
    return Fixtures(raw, ds, run)


def report(outcomes: list[Outcome]) -> str:
    clean = sum(o.clean for o in outcomes)
    lines = [f"{o.case}: {'; '.join(o.problems)} [{o.stderr}]" for o in outcomes if not o.clean]
    return "\n".join([*lines, f"{clean} clean / {len(outcomes)} total"])


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--in-process", action="store_true", help="call magvla in this process (fast)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    _stand_in_libum()
    with tempfile.TemporaryDirectory(prefix="magvla-faults-") as tmp:
        work = Path(tmp)
        fx = make_fixtures(work)
        outcomes = run_campaign(fx, work, run_in_process if args.in_process else run_subprocess)
    if args.json:
        print(
            json.dumps(
                {
                    "clean": sum(o.clean for o in outcomes),
                    "total": len(outcomes),
                    "cases": [o.__dict__ for o in outcomes],
                }
            )
        )
    else:
        print(report(outcomes))
    sys.exit(0 if all(o.clean for o in outcomes) else 1)


if __name__ == "__main__":
    main()
