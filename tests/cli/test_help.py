"""Every command and subcommand answers --help (and -h), with its literal text intact, on a pipe as on a terminal."""

import subprocess
import sys
from pathlib import Path

import pytest
import typer

from cli.main import app, main

ROOT = Path(__file__).resolve().parents[2]


def _paths(command, prefix=()):
    yield prefix
    for name, sub in getattr(command, "commands", {}).items():
        yield from _paths(sub, (*prefix, name))


COMMANDS = list(_paths(typer.main.get_command(app)))
LITERALS = {
    ("record",): [
        "KIND@SECONDS[:ARM][/EPISODE]",
        "magvla record --backend sim --task A --episodes 3 --seed 0 --out RAW",
    ],
    ("label-phases",): ['{"ranges": [[first_frame, last_frame, phase], ...]}'],
    ("build-dataset",): ["--skip-damaged", "--include-timeout", "A ratio, not counts", "2/1/1 at 60:9:6"],
    ("recover",): ["RAW/quarantine/"],
    ("inspect",): ["magvla inspect RAW --episode 0 --save raw0.rrd"],
    (): ["--version", "record", "sim"],
}


def test_every_command_is_listed() -> None:
    names = {p[0] for p in COMMANDS if p}
    assert {"record", "recover", "label-phases", "build-dataset", "inspect", "train", "evaluate"} <= names
    assert {"replay", "rollout", "demo", "sim"} <= names and ("sim", "preview") in COMMANDS


@pytest.mark.parametrize("path", COMMANDS, ids=lambda p: " ".join(p) or "magvla")
@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_help_renders_with_its_literals(path: tuple[str, ...], flag: str, capsys: pytest.CaptureFixture) -> None:
    assert main([*path, flag]) == 0
    out, err = capsys.readouterr()
    assert out.startswith(f"Usage: magvla {' '.join(path)}".rstrip()) and not err
    for literal in LITERALS.get(path, []):
        assert literal in out, (path, literal)


def test_version_and_help_in_a_real_process() -> None:
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    run = [sys.executable, "-m", "cli.main"]
    done = subprocess.run([*run, "--version"], capture_output=True, text=True, env=env)
    assert done.returncode == 0 and done.stdout.startswith("magvla ")
    done = subprocess.run([*run, "record", "--help"], capture_output=True, text=True, env=env)
    assert done.returncode == 0 and "KIND@SECONDS[:ARM][/EPISODE]" in done.stdout and "Traceback" not in done.stderr
