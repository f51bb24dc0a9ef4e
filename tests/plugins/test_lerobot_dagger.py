"""LeRobot's dagger (``lerobot-rollout --strategy.type=dagger``) on magvla_sim with Mag-VLA and the scripted operator,
with position-target actions, as docs/lerobot.md runs it: its keys from a terminal (a pseudo-terminal here), the
arms held while paused, and its corrections imported (``magvla import-lerobot``) into a session that trains."""

from __future__ import annotations

import json
import os
import pty
import select
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from magvla_model.evaluate import policy_dir
from tests import zygote

BIN = Path(sys.executable).parent
DOC = Path(__file__).resolve().parents[2] / "docs" / "lerobot.md"
READY = "Using terminal keyboard input"  # LeRobot's key listener is up: the loop starts
# after READY: 1.5 s autonomous, then paused 1.5 s, then a 3 s correction (its first ~1 s the handover's slide)
KEYS = ((1.5, " "), (3.0, "\t"), (6.0, "\t"), (6.3, "\x1b"))


def documented_dagger() -> list[str]:
    """docs/lerobot.md's dagger command (its arguments), as the docs test reads the page."""
    from tests.test_docs import documented_commands, run_by_the_dagger_test

    [args] = [
        shlex.split(line)[1:]
        for _, line in documented_commands(docs=[DOC])
        if line.startswith(".venv/bin/lerobot-rollout") and run_by_the_dagger_test("lerobot.md", line)
    ]
    return args


def documented_after_dagger() -> list[list[str]]:
    """docs/lerobot.md's magvla commands on what the dagger recorded (their arguments)."""
    from tests.test_docs import documented_commands, run_by_the_dagger_test

    return [
        shlex.split(line)[1:]
        for _, line in documented_commands(docs=[DOC])
        if line.startswith(".venv/bin/magvla ") and run_by_the_dagger_test("lerobot.md", line)
    ]


def _run_dagger(work: Path, policy: Path) -> tuple[Path, dict[str, float], np.ndarray, str]:
    """The documented command under a pseudo-terminal, its keys sent at KEYS: (the dataset's folder, when each key
    was sent (monotonic s), the robot's observations (time s, 4 states), LeRobot's log)."""
    args = [a.replace("RUN/policy", str(policy)) for a in documented_dagger()]
    trace = work / "observations.txt"
    env = {**os.environ, "HF_LEROBOT_HOME": str(work / "lr"), "HF_LEROBOT_CALIBRATION": str(work / "calibration")}
    env["MAGVLA_OBSERVATION_TRACE"] = str(trace)
    master, slave = pty.openpty()
    process = zygote.popen(
        [str(BIN / "lerobot-rollout"), *args], stdin=slave, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        cwd=work, env=env,
    )  # fmt: skip
    os.close(slave)
    log, sent, ready_at = b"", {}, None
    deadline = time.monotonic() + 120
    watched = [master]
    try:
        assert process.stderr is not None
        err = process.stderr.fileno()
        while process.poll() is None and time.monotonic() < deadline:
            readable, _, _ = select.select([err, *watched], [], [], 0.02)
            if err in readable:
                log += os.read(err, 65536)
            if master in readable:
                try:
                    os.read(master, 65536)  # what the terminal echoes (it must not fill up)
                except OSError:  # EIO: the program closed its end of the terminal (it is ending)
                    watched = []
            if ready_at is None and READY.encode() in log:
                ready_at = time.monotonic()
            now = time.monotonic()
            for at, key in KEYS:
                if ready_at is not None and key + str(at) not in sent and now >= ready_at + at:
                    os.write(master, key.encode())
                    sent[key + str(at)] = now
        log += process.stderr.read() if process.poll() is not None else b""
    finally:
        if process.poll() is None:
            process.kill()
        process.wait()
        os.close(master)
    text = log.decode(errors="replace")
    assert process.returncode == 0 and len(sent) == len(KEYS), text[-3000:]
    rows = [line.split() for line in trace.read_text().splitlines()]
    observed = np.array([[int(r[0]) / 1e9, *map(float, r[1:5])] for r in rows])
    root = next(a.split("=", 1)[1] for a in args if a.startswith("--dataset.root="))
    return work / root, sent, observed, text


@pytest.mark.slow
def test_dagger_holds_the_arms_while_paused_and_its_correction_imports_labels_builds_and_trains(
    tiny_run: Path, docs_raw: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The documented dagger, then lerobot.md's commands after it (import-lerobot, label-phases, build-dataset with
    the demonstrations, train), as the docs test runs a page's commands (tests/test_docs.py's sizes): the
    correction becomes an intervention episode in train. One test: the recording is this test's alone (a second
    test sharing it would wait for it on the other worker)."""
    root, sent, observed, log = _run_dagger(tmp_path, policy_dir(tiny_run).resolve())
    pause, correct, done = sent[" 1.5"], sent["\t3.0"], sent["\t6.0"]
    assert "Phase transition: autonomous -> paused" in log and "Correction 1/" in log, log[-3000:]
    t, state = observed[:, 0], observed[:, 1:]
    autonomous = state[t < pause]
    assert np.abs(np.diff(autonomous, axis=0)).sum() > 0  # the policy moved the arms
    # paused (from 0.5 s after the key: the loop's next step, and the arms' last move done, to the correction's
    # key): every observation within a tick of the first; LeRobot sends the last target again, which holds (a delta
    # sent again kept moving: ~3,000 ticks in 4 s, docs/lerobot.md)
    held = state[(t > pause + 0.5) & (t < correct)]
    assert len(held) >= 5 and np.abs(held - held[0]).max() <= 1.0, np.abs(held - held[0]).max()
    corrected = state[(t > correct) & (t < done)]
    assert np.abs(corrected[-1] - corrected[0]).max() > 20  # the operator moved them
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/rollout_magvla_dagger", root=root, video_backend="pyav")
    assert ds.meta.features["action"]["names"] == ["x_left.pos", "y_left.pos", "x_right.pos", "y_right.pos"]
    assert ds.meta.total_episodes == 1 and ds.meta.fps == 10
    flags = np.asarray(ds.hf_dataset.with_format("numpy")["intervention"]).reshape(-1)
    assert flags.all() and len(flags) >= 10  # corrections only: the operator's frames, tagged
    assert root == tmp_path / "DAGGER"
    _import_label_build_and_train(tmp_path, docs_raw, monkeypatch)


def _import_label_build_and_train(tmp_path: Path, docs_raw: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """In ``tmp_path``, where the dagger recorded DAGGER: the page's commands after it, and what they made."""
    import shutil

    from cli.main import main
    from magvla_data.record.reader import read_episode
    from tests.test_docs import small

    shutil.copytree(docs_raw, tmp_path / "RAW", ignore=shutil.ignore_patterns(".magvla*"))
    monkeypatch.chdir(tmp_path)
    commands = documented_after_dagger()
    assert [c[0] for c in commands] == ["import-lerobot", "label-phases", "build-dataset", "train"]
    for command in commands:
        assert main(small(command)) == 0, command
    [path] = sorted((tmp_path / "RAW2").glob("episode_*.mcap"))
    episode = read_episode(path)
    assert episode.meta["intervention"] is True and episode.meta["imported_from"]["format"] == "lerobot"
    assert episode.meta["backend"] == "sim-realtime" and not episode.problems()
    # what LeRobot recorded, frame for frame: the arms' states, and each frame (through the recorders' JPEG)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    source = LeRobotDataset("local/dagger", root=tmp_path / "DAGGER", video_backend="pyav")
    recorded = np.asarray(source.hf_dataset.with_format("numpy")["observation.state"])
    left = np.array([r["position_ticks"][:2] for r in episode.topics["/manipulator/left"]])
    assert len(episode.frames) == len(left) == len(recorded) >= 10
    np.testing.assert_allclose(left, recorded[:, :2])
    for row in (0, len(recorded) - 1):
        lerobot_frame = source[row]["observation.images.microscope"].mul(255).round().byte().permute(1, 2, 0).numpy()
        assert np.abs(episode.frames[row].decode().astype(int) - lerobot_frame).mean() < 3.0
    episodes = json.loads((tmp_path / "DS2" / "split.json").read_text())["episodes"]
    imported = [e for key, e in episodes.items() if key.startswith("RAW2/")]
    assert len(imported) == 1 and imported[0]["split"] == "train" and imported[0]["intervention"], episodes
    assert (tmp_path / "RUN2" / "policy" / "config.json").is_file()
