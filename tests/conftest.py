"""Shared fixtures: the real SDK packages over C-level stand-ins of their libraries (tests/stubs), a camera fake."""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import typer
import typer.main
import typer.testing
from hypothesis import settings

from tests.mocks import fake_cv2_capture
from tests.stubs import TouchStand, UmpStand, build

# property tests draw the same examples on every run (the suite is deterministic); a failure found once stays found
settings.register_profile("magvla", derandomize=True)
settings.load_profile("magvla")

THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OPENCV_FOR_THREADS_NUM")

# Nothing a test runs asks the hub, nor reads or writes the user's Hugging Face cache (their tokens, their
# downloaded weights: a test of "the weights are missing" must not find them there). Set here, before any test
# module imports huggingface_hub (which reads both once, at import), and the same for every process of the run:
# xdist's workers inherit the first process's folder, and the programs the tests start see the values their own
# test process saw (so they share its zygote, tests/zygote.py). A test that needs another value sets its own.
os.environ["HF_HUB_OFFLINE"] = "1"
if "MAGVLA_TEST_HF_HOME" not in os.environ:  # the first pytest process of the run: the folder, removed at its exit
    os.environ["MAGVLA_TEST_HF_HOME"] = tempfile.mkdtemp(prefix="magvla-test-hf-")
    atexit.register(shutil.rmtree, os.environ["MAGVLA_TEST_HF_HOME"], True)
os.environ["HF_HOME"] = os.environ["MAGVLA_TEST_HF_HOME"]
# The same for the temp folder: what a test, a program it starts or a library they use leaves there (LeRobot writes a
# config copy to it at every policy load and never removes it; a benchmark keeps its logs) goes to the run's own
# folder, removed at the run's exit, instead of piling up in the machine's /tmp run after run.
if "MAGVLA_TEST_TMPDIR" not in os.environ:
    os.environ["MAGVLA_TEST_TMPDIR"] = tempfile.mkdtemp(prefix="magvla-test-tmp-")
    atexit.register(shutil.rmtree, os.environ["MAGVLA_TEST_TMPDIR"], True)
os.environ["TMPDIR"] = os.environ["MAGVLA_TEST_TMPDIR"]
tempfile.tempdir = None  # tempfile reads TMPDIR again at its next call

# typer's CliRunner builds the click command of the app it is given at every invoke, evaluating every command's
# type hints again; the suite invokes magvla's app hundreds of times a run: each app's command is built once here (as
# cli.main.main does for a process), the app kept so that its id stays its own
_COMMANDS: dict[int, tuple[typer.Typer, Any]] = {}


def _command_once(app: typer.Typer) -> Any:
    if id(app) not in _COMMANDS:
        _COMMANDS[id(app)] = (app, typer.main.get_command(app))
    return _COMMANDS[id(app)][1]


typer.testing._get_command = _command_once  # the name typer.testing.CliRunner.invoke calls

if os.environ.get("PYTEST_XDIST_WORKER"):
    # One compute thread per worker (and per process a test starts: they inherit the environment). With -n 2 on
    # 2 cores, the default of one OpenMP thread per core oversubscribes the machine and the spinning threads of
    # one worker take the other's CPU: the model tests ran 4x slower (55 s against 13 s for test_policy.py).
    for _var in THREAD_VARS:
        os.environ.setdefault(_var, "1")


@pytest.fixture(scope="session", autouse=True)
def _never_the_real_libum():
    """No test (nor a magvla process a test starts) loads the real libum: it broadcasts UDP to 169.254/16."""
    import os

    os.environ["MAGVLA_LIBUM"] = str(build("libum"))
    try:
        import sensapex

        from tests.stubs import load_libum

        sensapex.UMP._lib = load_libum()
    except ImportError:
        pass
    yield


@pytest.fixture(autouse=True)
def _ordinary_scheduling_after_each_test():
    """A LeRobot encoder a test ran in this worker (SVT-AV1, as root in CI) leaves the worker's threads SCHED_FIFO
    99 (``magvla_data.scheduling``): every process a later test starts would inherit it, and starve the machine
    (a headless Chromium spinning at that priority left ordinary tasks 5 % of the CPU for minutes)."""
    yield
    from magvla_data.scheduling import demote, realtime_threads

    demote(realtime_threads())


# Who set each environment variable last: the file of the code that called ``os.environ[...] = ...`` (or its
# setdefault, update, pop, del). A test must leave the environment as it found it, but only what code of this
# repository set counts: libraries set names for themselves when first imported or used (PyGame's prompt, torch's
# compiler cache), whichever test comes first
_REPO = str(Path(__file__).resolve().parents[1])
_SET_BY: dict[str, str] = {}
_STDLIB_FRAMES = ("/os.py", "/_collections_abc.py", "<frozen os>", "<frozen _collections_abc>")


def _caller() -> str:
    frame = sys._getframe(2)
    while frame is not None and frame.f_code.co_filename.endswith(_STDLIB_FRAMES):
        frame = frame.f_back
    return frame.f_code.co_filename if frame is not None else ""


def _tracked(method: Callable[..., Any]) -> Callable[..., Any]:
    def call(self: Any, key: str, *args: Any) -> Any:
        _SET_BY[key] = _caller()
        return method(self, key, *args)

    return call


os._Environ.__setitem__ = _tracked(os._Environ.__setitem__)  # type: ignore[method-assign]
os._Environ.__delitem__ = _tracked(os._Environ.__delitem__)  # type: ignore[method-assign]
# what magvla's libraries set for their whole process on purpose (os.environ.setdefault at first use)
PROCESS_WIDE_ENV = {"SVT_LOG", "HF_HUB_OFFLINE", "HF_DATASETS_DISABLE_PROGRESS_BARS"}


def _ours(key: str) -> bool:
    where = _SET_BY.get(key, "")
    return where.startswith(_REPO) and "/.venv/" not in where and key not in PROCESS_WIDE_ENV


@pytest.fixture(autouse=True)
def _environment_as_it_was():
    """A test leaves the environment as it found it: a value left behind changes what later tests in the same
    worker see (the bridge's FFmpeg options left in it made a video file read no frame in another test)."""
    before = dict(os.environ)
    yield
    keys = set(before) | set(os.environ)
    changed = sorted(k for k in keys if before.get(k) != os.environ.get(k) and _ours(k))
    assert not changed, f"the test left the environment changed: {changed} (monkeypatch.setenv restores a value)"


@pytest.fixture
def sensapex_sdk():
    """The real ``sensapex`` over the stand-in libum: uMp 1 and 2 at (10000, 10000, 5000) um; yields the devices."""
    stand = UmpStand({1: (10000.0, 10000.0, 5000.0), 2: (10000.0, 10000.0, 5000.0)})
    yield stand.devices
    stand.close()


@pytest.fixture
def openhaptics_sdk():
    """The real ``pyOpenHaptics`` over the stand-in libHD, with 'Left Touch' and 'Right Touch'; yields the stand."""
    stand = TouchStand(["Left Touch", "Right Touch"])
    yield stand
    stand.close()


@pytest.fixture
def fake_camera(monkeypatch: pytest.MonkeyPatch):
    """``cv2.VideoCapture`` replaced in the camera driver; yields the FakeCapture class."""
    import magvla_data.rig.opencv_camera as camera_module

    fake_cv2_capture.FakeCapture.instances = []
    monkeypatch.setattr(camera_module.cv2, "VideoCapture", fake_cv2_capture.FakeCapture)
    return fake_cv2_capture.FakeCapture


@pytest.fixture(scope="session")
def computed_once(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str, Callable[[], Any]], Any]:
    """``computed_once(key, compute)``: ``compute()``'s result, computed once per test run for every test and every
    xdist worker that asks for ``key`` (pickled under the run's shared folder, or ``MAGVLA_TEST_COMPUTED`` for every
    pytest run given it; a worker that asks while another computes it waits). Only for results that are a function of
    the key alone, such as seeded simulations and the session folders below (a path, made once: ~26 s of CPU for the
    three, which each worker used to build again on the same two cores; they are read-only to the tests, and a test
    that changes one works on a copy). A failed computation leaves nothing behind: the next to ask computes it again."""
    memo: dict[str, Any] = {}
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    root = tmp_path_factory.getbasetemp().parent / "shared" / "computed" if worker else None
    if os.environ.get("MAGVLA_TEST_COMPUTED"):  # `make unit`: its realtime run after the parallel one shares these too
        root = Path(os.environ["MAGVLA_TEST_COMPUTED"])

    def computed(key: str, compute: Callable[[], Any]) -> Any:
        if key in memo:
            return memo[key]
        if root is None:
            memo[key] = compute()
            return memo[key]
        import pickle

        from filelock import FileLock

        root.mkdir(parents=True, exist_ok=True)
        path = root / f"{key}.pickle"
        with FileLock(str(root / f"{key}.lock")):
            if path.is_file():
                memo[key] = pickle.loads(path.read_bytes())
            else:
                memo[key] = compute()
                tmp = path.with_suffix(f".tmp{os.getpid()}")
                tmp.write_bytes(pickle.dumps(memo[key]))
                os.replace(tmp, path)
        return memo[key]

    def peek(key: str) -> Any:
        """What ``key`` holds if some test has computed it by now, else None (never computes, never waits)."""
        if key not in memo and root is not None and (root / f"{key}.pickle").is_file():
            import pickle

            memo[key] = pickle.loads((root / f"{key}.pickle").read_bytes())  # written whole (os.replace)
        return memo.get(key)

    computed.peek = peek  # type: ignore[attr-defined]
    return computed


def _labelled_session(computed_once, tmp_path_factory: pytest.TempPathFactory, key: str, seconds: float) -> Path:
    """A recorded simulated session of 4 episodes of at most ``seconds`` (tasks A, B, C, A), labelled, made once."""
    from tests.synthetic import record_labelled_session

    return computed_once(key, lambda: record_labelled_session(tmp_path_factory.mktemp(key) / "RAW", seconds))


def _built(computed_once, tmp_path_factory: pytest.TempPathFactory, key: str, raw: Path) -> Path:
    """``raw`` built into a dataset (train 2, val 1, test 1 episodes; its short episodes end as timeouts), once; its
    videos x264 ultrafast (``FAST_VIDEO``: the default codec's own tests are tests/dataset/test_build.py's)."""
    from magvla_data.dataset.build import BuildConfig, build_dataset
    from tests.synthetic import FAST_VIDEO

    def build() -> Path:
        out = tmp_path_factory.mktemp(key) / "DS"
        build_dataset([raw], out, BuildConfig(seed=0, include_timeout=True, **FAST_VIDEO))
        return out

    return computed_once(key, build)


@pytest.fixture(scope="session")
def sim_raw(computed_once, tmp_path_factory: pytest.TempPathFactory):
    """A recorded simulated session of 4 short episodes (10 s; tasks A, B, C, A), labelled."""
    return _labelled_session(computed_once, tmp_path_factory, "sim_raw", 10.0)


@pytest.fixture(scope="session")
def sim_ds(sim_raw, computed_once, tmp_path_factory: pytest.TempPathFactory):
    """``sim_raw`` built into a dataset (train 2, val 1, test 1 episodes)."""
    return _built(computed_once, tmp_path_factory, "sim_ds", sim_raw)


@pytest.fixture(scope="session")
def docs_raw(computed_once, tmp_path_factory: pytest.TempPathFactory):
    """Like ``sim_raw`` with 3 s episodes: what the documentation pages start from (their commands need only run)."""
    return _labelled_session(computed_once, tmp_path_factory, "docs_raw", 3.0)


@pytest.fixture(scope="session")
def docs_ds(docs_raw, computed_once, tmp_path_factory: pytest.TempPathFactory):
    """``docs_raw`` built into a dataset (train 2, val 1, test 1 episodes)."""
    return _built(computed_once, tmp_path_factory, "docs_ds", docs_raw)


TRIM_S = 1.5  # history_ds: where its trimmed episode's kept span starts


def history_state(t_s: np.ndarray | float) -> np.ndarray:
    """history_ds's trimmed episode: the arms at time t (s), ticks; they move one way, then turn at the trim."""
    t = np.asarray(t_s, dtype=float)
    before = np.minimum(t, TRIM_S)
    after = np.maximum(t - TRIM_S, 0.0)
    return np.stack([1000 + 200 * before - 300 * after, 2000 + 0 * t, 3000 - 100 * before, 4000 + 50 * t], axis=-1)


@pytest.fixture(scope="session")
def history_ds(computed_once, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dataset of 3 synthetic demonstrations (RAW) and one episode of RAW2 trimmed to start at TRIM_S (as an
    intervention is at its takeover) whose arms turn there, built with the default history_s (0.5 s), RAW2
    train-only: DS/train holds the trimmed episode, after 5 history-only rows."""
    from magvla_data.dataset.build import BuildConfig, build_dataset
    from magvla_data.labels import label_file
    from magvla_data.record.curation import decide
    from magvla_data.record.session import Session
    from tests.synthetic import FAST_VIDEO, regular, write_episode

    def build() -> Path:
        root = tmp_path_factory.mktemp("history")
        raw = Session.open(root / "RAW")
        for task in "ABC":
            write_episode(raw, task, regular(3.0))
        raw2 = Session.open(root / "RAW2")
        path = write_episode(raw2, "B", regular(4.0), state_fn=history_state)
        _, state = decide(root / "RAW2", 0, "trim", episodes={0: raw2.episodes[0].duration_s}, start_s=TRIM_S)
        label_file(path, trim=state.trim)
        build_dataset([root / "RAW", root / "RAW2"], root / "DS", BuildConfig(train_only=("RAW2",), **FAST_VIDEO))
        return root / "DS"

    return computed_once("history_ds", build)


@pytest.fixture(scope="session")
def tiny_run(sim_ds, computed_once, tmp_path_factory: pytest.TempPathFactory):
    """A run of the cpu-tiny preset trained for a few steps on ``sim_ds``."""
    from dataclasses import replace

    from magvla_model.presets import get_preset
    from magvla_model.train import train

    preset = get_preset("cpu-tiny")
    cfg = replace(preset.train, steps=6, batch_size=8, micro_batch=8, eval_every=3, save_every=3, val_samples=16)

    def make() -> Path:
        run = tmp_path_factory.mktemp("runs") / "RUN"
        train(sim_ds, run, preset.policy, cfg, preset="cpu-tiny")
        return run

    return computed_once("tiny_run", make)


# the longest tests (seconds in a `make unit` run on the 2-core machine, 2026-12-25, `--durations`), started first
# in this order; a test that first asks for a shared fixture pays for it (the pipelines' paper_session_toy and
# paper_scale_toy, ~12 s each)
HEAVIEST = (
    "test_the_paper_session",  # ~1 s, after paper_session_toy (~12 s: the pipelines' session and dataset)
    "test_the_paper_scale_pipeline",  # ~1 s, after paper_scale_toy (~12 s more: its trainings and rollouts)
    "lerobot_record.py",  # 23 s: the benchmark's five programs, its recordings paced in real time
    "test_quick_demo",  # 20 s
    "test_the_corrections_pipeline",  # 17-22 s, once paper_scale_toy is made (not waiting on it)
    "test_select_in_worker_processes",  # 19 s: two spawned workers import torch
    "hardware.md",  # 18 s
    "test_dagger_holds",  # 17-20 s: LeRobot's dagger, its keys on the wall clock, then import, build and train
    "test_kill_9_at_every_stage",  # 18 s
    "test_lerobot_record_drives",  # 18 s, much of it real time (LeRobot's loop paces a 10 s episode)
    "test_lerobot_teleoperate_and_replay",  # the replay waits for that recording, then replays it in real time
    "label_flags.py",  # 6-15 s each of its two runs
    "over_20_seeds",  # 4-11 s each, 12 of them
    "curation.md",  # 17 s
    "test_two_processes",  # 16 s
    "lerobot.md",  # 10-15 s a part
    "results.md",  # 6-9 s a part
    "evaluation.md",
    "getting-started.md",
    "test_every_bad_input_and_fault",  # 8-11 s a part
    "test_a_takeover_is_recorded",  # 10-17 s
)


REALTIME_PATHS = pytest.StashKey[set[Path]]()


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The heaviest tests first, then the other slow end-to-end ones (stable order otherwise): the workers share
    them from the start instead of the last of them becoming the suite's tail. Runs before ``-m`` deselects any,
    and keeps the files of the realtime tests for tests/test_layout.py (the Makefile's realtime run)."""
    config.stash[REALTIME_PATHS] = {Path(str(i.path)) for i in items if i.get_closest_marker("realtime")}

    def rank(item: pytest.Item) -> tuple[int, int]:
        heavy = next((i for i, name in enumerate(HEAVIEST) if name in item.nodeid), len(HEAVIEST))
        return (heavy, 0 if item.get_closest_marker("slow") else 1)

    items.sort(key=rank)


@pytest.fixture
def tmpfs(tmp_path: Path):
    """``tmpfs(size)``: a real small file system (a tmpfs of ``size``, e.g. "3m") for the test's life, so that a
    test can fill a disk (CI runs as root). Skipped where mounting is not allowed."""
    import subprocess

    mounts: list[Path] = []

    def mount(size: str) -> Path:
        mnt = tmp_path / f"fs{len(mounts)}"
        mnt.mkdir()
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)], capture_output=True)
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
        mounts.append(mnt)
        return mnt

    yield mount
    for mnt in mounts:
        subprocess.run(["umount", "-l", str(mnt)], check=False)
