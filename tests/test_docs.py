"""Every magvla command shown in README.md and docs/*.md runs as written (with short simulated episodes).

One test per document: its commands are taken from ```bash (and ```python) blocks, in file order, and run in a
scratch folder of its own, so that later commands see what earlier ones made. What a page takes from an earlier
page (a labelled RAW, a dataset DS, a trained RUN) comes from the shared session fixtures instead (``INPUTS``), so
the pages run in parallel and one failure does not cascade. Simulated recordings get ``--max-duration`` appended
to keep the suite fast; commands that need lab hardware or the network must fail cleanly: exit code 2 and one
line naming the problem.
"""

from __future__ import annotations

import io
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest

from tests import zygote
from tests.conftest import THREAD_VARS
from tests.synthetic import FAST_VIDEO_ARGS

ROOT = Path(__file__).resolve().parents[1]
# the order a newcomer reads them in: later pages use what earlier ones made (RAW before DS)
ORDER = [
    "README.md",
    "getting-started.md",
    "simulator.md",
    "recording.md",
    "hardware.md",
    "labels.md",
    "prompts.md",
    "dataset.md",
    "curation.md",
    "lerobot.md",
    "training.md",
    "evaluation.md",
    "results.md",
]
DOCS = sorted(
    [ROOT / "README.md", *(ROOT / "docs").glob("*.md")],
    key=lambda p: (ORDER.index(p.name) if p.name in ORDER else len(ORDER), p.name),
)
MAGVLA = [sys.executable, "-m", "cli.main"]
HUB_PRESETS = ("magvla-7b", "magvla-3b", "gemma3-4b", "minicpm-v")
# commands run in the test's own process (cli.main.main, as the console script calls it): a fresh interpreter per
# command spent 4-6 s importing torch, transformers and LeRobot, most of a page's time. Commands whose outcome
# depends on what the environment held at import time stay in a subprocess with its own environment: hardware
# (the libum stand-in), push (HF_HUB_OFFLINE) and LeRobot's tools. (A hub preset's --model-id ~/weights/... is
# read at run time: HOME is the page's folder, so the weights are missing in this process too.)
IN_PROCESS = {"record", "recover", "label-phases", "build-dataset", "train", "evaluate", "replay", "rollout"}
IN_PROCESS |= {"inspect", "episodes", "report", "sim", "export", "select"}
# lerobot.md's record / teleoperate / replay block: the plugin test runs it as written (the 10 s episode), reading
# the commands from the page, so running them here again at a shorter length would only repeat it
PLUGIN_TOOLS = {"lerobot-record", "lerobot-teleoperate", "lerobot-replay"}
# lerobot.md's lerobot-eval commands on the magvla env: tests/plugins/test_lerobot_{env,policy}.py run them as
# written, with the policies ACT_POLICY (a LeRobot ACT) and RUN/policy (Mag-VLA) stand for, and two short episodes
ENV_TOOLS = {"lerobot-eval"}
# curation.md's lerobot-edit-dataset command: tests/dataset/test_lerobot_tools.py runs it as written on a copy of
# sim_ds and checks what it left (the page's next command, magvla train, still runs here)
EDIT_TOOLS = {"lerobot-edit-dataset"}

# lerobot.md's dagger command and the magvla commands on what it records: tests/plugins/test_lerobot_dagger.py runs
# them (the dagger under a pseudo-terminal, its keys timed; here it would run without keys and record nothing)
DAGGER_FOLDERS = ("DAGGER", "RAW2", "DS2")


def run_by_the_dagger_test(doc: str, command: str) -> bool:
    words = shlex.split(command)
    return doc == "lerobot.md" and ("--strategy.type=dagger" in words or bool(set(words) & set(DAGGER_FOLDERS)))


# what a page uses that an earlier page made: folder name -> the session fixture that stands in for it
INPUTS: dict[str, dict[str, str]] = {
    "labels.md": {"RAW": "docs_raw"},
    "prompts.md": {"RAW": "docs_raw"},
    "dataset.md": {"RAW": "docs_raw"},
    "lerobot.md": {"DS": "docs_ds", "RAW": "docs_raw", "RUN": "tiny_run"},
    "training.md": {"DS": "docs_ds"},
    "evaluation.md": {
        "DS": "docs_ds",
        "RUN": "tiny_run",
        "RUN_flow": "tiny_run",
        "RUN_seed1": "tiny_run",
        "RAW": "docs_raw",
    },
}

# a long page runs in parts (each test well under 30 s): a part starts at the first command that begins with the
# given words, and what the page's earlier parts made comes from the session fixtures, as INPUTS does across pages
PARTS: dict[str, list[tuple[str, dict[str, str]]]] = {
    "getting-started.md": [("label-phases MY_RAW", {"MY_RAW": "docs_raw"}), ("train MY_DS", {"MY_DS": "docs_ds"})],
    "curation.md": [(".venv/bin/lerobot-edit-dataset", {"CDS": "docs_ds"})],
    "lerobot.md": [(".venv/bin/lerobot-train", {}), (".venv/bin/lerobot-rollout", {"RUN": "tiny_run"})],
    "training.md": [("train DS --out RUN_7B", {})],
    "evaluation.md": [
        ("select RUN ", {}),
        ("rollout RUN --backend sim --task A --trials 20 --corrections", {}),
        ("train DS2", {"DS2": "docs_ds"}),
    ],
    "results.md": [
        ("build-dataset BENCH_RAW", {"BENCH_RAW": "docs_raw"}),
        ("train BENCH_DS --out BENCH_ACT ", {"BENCH_DS": "docs_ds"}),
        ("rollout BENCH_ACT ", {"BENCH_DS": "docs_ds", "BENCH_ACT": "tiny_run", "BENCH_MLP": "tiny_run"}),
        ("train BENCH_DS --out BENCH_ACT2000", {"BENCH_DS": "docs_ds", "BENCH_ACT": "tiny_run"}),
    ],
}


def page_parts(doc: Path) -> list[tuple[list[str], dict[str, str]]]:
    """(commands, inputs) of each part of ``doc``, in order; the first part's inputs are ``INPUTS``'."""
    commands = [c for _, c in documented_commands(with_python=True, docs=[doc])]
    parts: list[tuple[list[str], dict[str, str]]] = [([], INPUTS.get(doc.name, {}))]
    starts = list(PARTS.get(doc.name, []))
    for command in commands:
        words = command.removeprefix(".venv/bin/magvla ")
        if starts and words.startswith(starts[0][0]):
            parts.append(([], {**INPUTS.get(doc.name, {}), **starts.pop(0)[1]}))
        parts[-1][0].append(command)
    assert not starts, f"{doc.name}: no command begins a part with {starts[0][0]!r}"
    return parts


def _outputs(command: str) -> set[str]:
    """The folders a documented command makes (its --out and --corrections)."""
    words = shlex.split(command)
    return {words[i + 1].split("/")[0] for i, w in enumerate(words[:-1]) if w in ("--out", "--corrections")}


def documented_commands(with_python: bool = False, docs: list[Path] | None = None) -> list[tuple[str, str]]:
    """(doc, command) in reading order; python snippets come as ("doc", "python:<code>")."""
    out = []
    for doc in DOCS if docs is None else docs:
        for lang, block in re.findall(r"```(bash|python)\n(.*?)```", doc.read_text(), flags=re.S):
            if lang == "python":
                if with_python:
                    out.append((doc.name, "python:" + block))
                continue
            for line in block.splitlines():
                line = line.split("  #")[0].strip()
                if line.startswith((".venv/bin/magvla ", ".venv/bin/lerobot-")):
                    out.append((doc.name, line))
    return out


def _set(args: list[str], flag: str, value: str) -> list[str]:
    """args with ``flag value`` (replaced when present)."""
    if flag in args:
        i = args.index(flag)
        return [*args[: i + 1], value, *args[i + 2 :]]
    return [*args, flag, value]


def small(args: list[str]) -> list[str]:
    """A documented command at test size: short episodes, few of them, fast videos, a few training steps, short
    trials."""
    args = [a for a in args if not a.startswith("[")]  # optional flags shown as [--live]
    if "rig-simulated.yaml" in args and args[0] == "record":  # a rehearsal: well into the transport is enough
        return _set(args, "--max-duration", "9")
    if "hardware" in args:
        return args
    if args[0] == "record":  # 3 s episodes (5 s where a fault is injected at 3 s: it must happen)
        seconds = "5" if "--inject-fault" in args else "3"
        args = _set(_set(args, "--max-duration", seconds), "--jpeg-quality", "60")
        if "--episodes" in args:
            args = _set(args, "--episodes", str(min(3, int(args[args.index("--episodes") + 1]))))
    if args[0] == "build-dataset":
        if "--include-timeout" not in args:
            args = [*args, "--include-timeout"]  # the shortened recordings above end at --max-duration
        if "--vcodec" not in args:  # the videos need only exist (the default codec's own tests:
            args = [*args, *FAST_VIDEO_ARGS]  # tests/dataset/test_build.py), as in the shared datasets
    if args[:2] == ["sim", "preview"]:
        args = _set(args, "--max-duration", "3")
    if args[0] == "train":
        args = _set(_set(_set(args, "--steps", "2"), "--batch-size", "4"), "--eval-every", "2")
    if args[0] == "rollout":
        args = _set(_set(args, "--trials", "1"), "--max-duration", "2")
        if "--corrections" in args:  # a takeover after the policy's first 2 s, 3 s long
            args = _set(_set(_set(args, "--max-duration", "4"), "--stall", "1"), "--takeover-max", "3")
    if args[0] == "select":  # one short trial per task and candidate, in this process
        args = _set(_set(_set(args, "--trials", "1"), "--max-duration", "2"), "--jobs", "1")
    return args


def small_lerobot(tool: str, args: list[str]) -> list[str]:
    """A documented LeRobot command at test size: ACT's baseline for one step of batch 1 (a step of batch 2 at
    1280x960 took 26 s on one core; one step goes through the same loading, model and optimiser); a rollout for 2 s
    of its loop."""
    sizes = {"lerobot-train": {"--steps": "1", "--batch_size": "1"}, "lerobot-rollout": {"--duration": "2"}}
    if tool not in sizes:
        return args
    sized = sizes[tool]
    flags = [a.split("=", 1)[0] for a in args]
    return [f"{flag}={sized[flag]}" if flag in sized else a for flag, a in zip(flags, args, strict=True)]


def _time_command(path: Path, doc: str, command: str, _started: dict[str, tuple[float, str]] = {}) -> None:  # noqa: B006
    """Append the previous command's seconds of ``doc`` to ``path`` (called before each command, and at the end)."""
    import time

    now = time.monotonic()
    if doc in _started:
        t0, previous = _started[doc]
        with path.open("a") as f:
            f.write(f"{doc}\t{now - t0:.2f}\t{previous[:150]}\n")
    _started[doc] = (now, command)


def _arrow_exit_abort(result: subprocess.CompletedProcess) -> bool:
    """Whether a LeRobot tool died at interpreter exit in Arrow's thread-pool teardown (apache/arrow#34314) after it
    had saved its dataset, as docs/curation.md tells users: the page's next command loads what it saved."""
    return (
        result.returncode in (-6, 134)
        and "terminate called without an active exception" in result.stderr
        and "Dataset saved to" in result.stderr
    )


def _program_env(env: dict[str, str], doc: str, command: str) -> dict[str, str]:
    """The environment of ``command`` of page ``doc`` run as a program of its own (LeRobot's tools, magvla's
    hardware commands): the page's, over the test process's HOME, PATH and PYTHONPATH (magvla is installed; a
    command naming a ``~`` path would need the page's HOME, and fails the test), so that it is forked from the
    zygote that imported torch and transformers for this process's programs (tests/zygote.py) instead of spending
    ~4-7 s of CPU importing them afresh."""
    assert "~" not in command, f"{doc}: {command}: a ~ path needs the page's HOME (_program_env)"
    return {**os.environ, **{k: v for k, v in env.items() if k not in ("HOME", "PATH", "PYTHONPATH")}}


def _in_process(args: list[str], cwd: Path, env: dict[str, str], monkeypatch: pytest.MonkeyPatch):
    """``magvla ARGS`` run by ``cli.main.main`` in this process, in ``cwd`` with ``env``; a CompletedProcess."""
    from cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with monkeypatch.context() as m:
        m.chdir(cwd)
        for key, value in env.items():
            if key not in ("PATH", "PYTHONPATH"):
                m.setenv(key, value)
        m.setattr(sys, "stdin", io.StringIO(""))
        with redirect_stdout(out), redirect_stderr(err):
            code = main(args)
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


def test_docs_show_commands() -> None:
    shown = {c.split()[1] for _, c in documented_commands() if c.startswith(".venv/bin/magvla ")}
    assert {
        "sim",
        "record",
        "recover",
        "label-phases",
        "build-dataset",
        "inspect",
        "train",
        "evaluate",
        "replay",
        "rollout",
        "demo",
        "rig",
    } <= shown


def test_every_page_with_commands_is_run_and_its_inputs_exist() -> None:
    pages = {d for d, _ in documented_commands(with_python=True)}
    assert pages <= {p.name for p in DOCS} and set(INPUTS) <= pages
    for page, inputs in INPUTS.items():
        made = {c.split("--out ")[1].split()[0] for d, c in documented_commands() if d == page and "--out " in c}
        assert not set(inputs) & made, f"{page} makes {set(inputs) & made} itself; drop it from INPUTS"
    for page in PARTS:  # a part stands in for what the page's earlier parts made, nothing else
        parts = page_parts(ROOT / "docs" / page)
        for k, (_, inputs) in enumerate(parts[1:], start=1):
            earlier = {out for commands, _ in parts[:k] for c in commands for out in _outputs(c)}
            extra = set(inputs) - set(INPUTS.get(page, {})) - earlier
            assert not extra, f"{page} part {k} takes {extra} from fixtures, but no earlier part makes them"


def test_the_lerobot_commands_left_to_the_plugin_test_are_the_ones_it_runs() -> None:
    from tests.plugins.test_lerobot_plugins import TOOLS, documented_tool_commands

    assert set(TOOLS) == PLUGIN_TOOLS
    shown = [(d, shlex.split(c)) for d, c in documented_commands() if Path(c.split()[0]).name in PLUGIN_TOOLS]
    assert {d for d, _ in shown} == {"lerobot.md"}, "only lerobot.md's commands are run by the plugin test"
    ran = documented_tool_commands()
    assert {Path(args[0]).name: args[1:] for _, args in shown} == ran and len(shown) == len(ran)


def test_the_lerobot_edit_command_is_the_one_the_tools_test_runs() -> None:
    from tests.dataset.test_lerobot_tools import documented_edit

    shown = [(d, c) for d, c in documented_commands() if Path(c.split()[0]).name in EDIT_TOOLS]
    assert [d for d, _ in shown] == ["curation.md"], "only curation.md shows lerobot-edit-dataset"
    assert shlex.split(shown[0][1])[1:] == documented_edit()


def test_the_lerobot_eval_commands_are_the_ones_the_env_and_policy_tests_run() -> None:
    from tests.plugins.test_lerobot_env import documented_evals

    shown = [(d, c) for d, c in documented_commands() if Path(c.split()[0]).name in ENV_TOOLS]
    assert {d for d, _ in shown} == {"lerobot.md"}, "only lerobot.md shows lerobot-eval; the plugin tests run it"
    assert sorted(shlex.split(c)[1:] for _, c in shown) == sorted(documented_evals().values())


PAGE_PARTS = [(d, k) for d in DOCS for k in range(len(page_parts(d))) if page_parts(d)[k][0]]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("doc", "part"), PAGE_PARTS, ids=[d.name if len(page_parts(d)) == 1 else f"{d.name}-{k}" for d, k in PAGE_PARTS]
)
def test_documented_commands_run(
    doc: Path, part: int, tmp_path: Path, request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch
) -> None:
    shutil.copytree(ROOT / "docs" / "examples", tmp_path / "examples")
    shutil.copy(ROOT / "docs" / "examples" / "rig.yaml", tmp_path / "rig.yaml")
    shutil.copy(ROOT / "docs" / "examples" / "rig-simulated.yaml", tmp_path / "rig-simulated.yaml")
    commands, inputs = page_parts(doc)[part]
    for name, fixture in inputs.items():
        shutil.copytree(request.getfixturevalue(fixture), tmp_path / name, ignore=shutil.ignore_patterns(".magvla*"))
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    env["MAGVLA_LIBUM"] = os.environ["MAGVLA_LIBUM"]  # the stand-in: the real libum would broadcast UDP
    env["HF_HUB_OFFLINE"] = "1"  # nothing leaves the machine: magvla push must say so in one line
    env["HF_LEROBOT_HOME"] = str(tmp_path / "lerobot_home")
    # the worker's one compute thread per process (tests/conftest.py), which a command would otherwise not get:
    # LeRobot's tools spread torch's and Arrow's pools over both cores, into the other worker's, and under that
    # load lerobot-edit-dataset twice died at exit in Arrow's thread-pool teardown (apache/arrow#34314)
    env.update({k: os.environ[k] for k in THREAD_VARS if k in os.environ})
    times = os.environ.get("MAGVLA_DOCS_TIMES")  # a file: each command's seconds appended (where a page's time goes)
    doc_name = doc.name
    for command in commands:
        if times:
            _time_command(Path(times), doc_name, command)
        if run_by_the_dagger_test(doc_name, command):
            continue
        if command.startswith(".venv/bin/lerobot-"):  # LeRobot's own tools on magvla datasets, as documented
            tool, *rest = shlex.split(command)
            if Path(tool).name in PLUGIN_TOOLS | ENV_TOOLS | EDIT_TOOLS:  # run as written by the tests named above
                continue
            rest = small_lerobot(Path(tool).name, rest)
            result = zygote.run(
                [str(Path(sys.executable).parent / Path(tool).name), *rest],
                cwd=tmp_path,
                capture_output=True,
                text=True,
                timeout=600,
                env=_program_env(env, doc_name, command),
            )
            assert result.returncode == 0 or _arrow_exit_abort(result), (
                f"{doc_name}: {command}\n{result.stderr[-2000:]}"
            )
            if Path(tool).name == "lerobot-rollout":  # a recording strategy: the dataset it names, with an episode
                root = next((a.split("=", 1)[1] for a in rest if a.startswith("--dataset.root=")), None)
                if root is not None:
                    info = json.loads((tmp_path / root / "meta" / "info.json").read_text())
                    assert info["total_episodes"] >= 1 and info["total_frames"] > 0, (doc_name, command, info)
            continue
        if command.startswith("python:"):  # in this process, as the magvla commands (a fresh one imports LeRobot)
            with monkeypatch.context() as m, redirect_stdout(io.StringIO()):
                m.chdir(tmp_path)
                exec(compile(command[7:], f"{doc_name} (python example)", "exec"), {"__name__": "__main__"})
            continue
        args = small(shlex.split(command)[1:])
        if args[0] == "demo":  # tests/cli/test_demo_cli.py runs it (the same command at --quick size)
            continue
        rehearsal = "rig-simulated.yaml" in args  # the simulated rig: the hardware path runs, and succeeds
        hardware = not rehearsal and ("hardware" in args or args[0] in ("rig", "push"))  # push: no network here
        needs_weights = args[0] == "train" and "--preset" in args and args[args.index("--preset") + 1] in HUB_PRESETS
        if args[0] == "review":  # a server: as written, until its page answers, then Ctrl-C
            result = _serve_review(args, tmp_path, env)
        elif args[0] in IN_PROCESS and not hardware:
            result = _in_process(args, tmp_path, env, monkeypatch)
        else:
            result = zygote.run(
                [*MAGVLA, *args],
                cwd=tmp_path,
                capture_output=True,
                text=True,
                timeout=600,
                env=_program_env(env, doc_name, command),
                stdin=subprocess.DEVNULL,
            )
        where = f"{doc_name}: {command}\n{result.stderr[-2000:]}"
        if needs_weights:  # no hub weights here: one line saying what to download, nothing written
            lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
            assert result.returncode == 2 and len(lines) == 1 and "the weights are not on this machine" in lines[0], (
                where
            )
            assert not (tmp_path / args[args.index("--out") + 1]).exists(), where
        elif hardware:  # no rig here (the libum stand-in finds no uMp): one line per missing device, exit code 2
            lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
            assert result.returncode == 2 and "Traceback" not in result.stderr, where
            assert lines and all(ln.startswith("magvla: error: ") for ln in lines), where
            assert len(lines) == 1 or args[0] == "rig", where
        else:
            assert result.returncode == 0, where


def _serve_review(args: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    """A documented ``magvla review`` as written: it prints its URL, the page's list of episodes answers there, and
    Ctrl-C stops it with exit code 0 (what a user does)."""
    import json
    import signal
    import urllib.request

    from tests.review.test_server import ctrl_c_as_in_a_terminal

    with open(cwd / ".review-stderr.txt", "w+") as err:  # a file, not a pipe: the exit is the process's alone
        child = subprocess.Popen(
            [*MAGVLA, *args],
            cwd=cwd,
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            env=env,
            preexec_fn=ctrl_c_as_in_a_terminal,  # a test run in the background inherits SIGINT ignored
        )
        assert child.stdout is not None
        first = child.stdout.readline()
        url = re.search(r"http://127\.0\.0\.1:\d+/\?token=\S+", first)
        if url is not None:
            try:
                with urllib.request.urlopen(url.group(0).replace("/?", "/api/episodes?"), timeout=60) as response:
                    assert json.loads(response.read())["episodes"], f"{args}: the page lists no episode"
            finally:
                child.send_signal(signal.SIGINT)
        code = child.wait(timeout=60)
        child.stdout.close()
        err.seek(0)
        return subprocess.CompletedProcess(args, code, first, err.read())


def test_only_arrows_abort_after_the_save_passes_for_a_lerobot_tool() -> None:
    def done(code: int, err: str) -> subprocess.CompletedProcess:
        return subprocess.CompletedProcess([], code, "", err)

    teardown = "terminate called without an active exception\n"
    assert _arrow_exit_abort(done(-6, "INFO Dataset saved to CDS/train\n" + teardown))
    assert not _arrow_exit_abort(done(-6, teardown))  # died before the dataset was saved
    assert not _arrow_exit_abort(done(1, "INFO Dataset saved to CDS/train\n" + teardown))
    assert not _arrow_exit_abort(done(-11, "INFO Dataset saved to CDS/train\n"))
