"""tests/zygote.py: a program forked from the zygote behaves as the same program started fresh. These use a zygote
that preloads only what they look at (LIGHT; the suite's own preloads torch, ~7 s of CPU to start): the mechanism
is the same."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests import zygote

PROGRAM = """
import json, os, sys, numpy
print(json.dumps({"argv": sys.argv, "cwd": os.getcwd(), "env": os.environ.get("MAGVLA_ZYGOTE_TEST"),
                  "path0": sys.path[0], "hub": "huggingface_hub.constants" in sys.modules,
                  "rand": float(numpy.random.rand()), "pid": os.getpid()}))
sys.stderr.write("to stderr\\n")
sys.exit(int(sys.argv[1]))
"""


LIGHT = ("numpy", "huggingface_hub.constants")


@pytest.fixture(autouse=True)
def _light_zygotes_end() -> Iterator[None]:
    """The light zygotes end with each test (a test process keeps MAX_ZYGOTES at most, for the suite's own)."""
    yield
    for key in [k for k in zygote._zygotes if k[0] == LIGHT]:
        zygote._zygotes.pop(key).close()


def _env(**extra: str) -> dict[str, str]:
    return {**os.environ, **extra}  # offline, tests/conftest.py


def test_a_forked_program_gets_its_argv_folder_environment_and_exit_code(tmp_path: Path) -> None:
    import json

    script = tmp_path / "program.py"
    script.write_text(PROGRAM)
    runs = [
        zygote.run(
            [sys.executable, str(script), str(code)],
            cwd=tmp_path,
            env=_env(MAGVLA_ZYGOTE_TEST=str(code)),
            capture_output=True,
            text=True,
            timeout=120,
            preload=LIGHT,
        )
        for code in (0, 3)
    ]
    said = [json.loads(r.stdout) for r in runs]
    assert [r.returncode for r in runs] == [0, 3] and all(r.stderr == "to stderr\n" for r in runs)
    assert [s["argv"] for s in said] == [[str(script), "0"], [str(script), "3"]]
    assert all(s["cwd"] == str(tmp_path) and s["path0"] == str(tmp_path) for s in said)
    assert [s["env"] for s in said] == ["0", "3"]
    assert all(s["hub"] for s in said)  # preloaded: the program did not import it
    assert said[0]["rand"] != said[1]["rand"]  # numpy seeded afresh in each child, not the zygote's state
    assert said[0]["pid"] != said[1]["pid"] and os.getpid() not in (said[0]["pid"], said[1]["pid"])


def test_kill_9_poll_and_wait_behave_as_a_subprocess(tmp_path: Path) -> None:
    child = zygote.popen(
        [sys.executable, "-u", "-c", "import time; print('up', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE,
        env=_env(),
        text=True,
        preload=LIGHT,
    )
    assert isinstance(child, subprocess.Popen)  # -c is not forked: an ordinary subprocess
    child.kill()
    child.wait()
    sleeper = tmp_path / "sleep.py"
    sleeper.write_text("import time\nprint('up', flush=True)\ntime.sleep(60)\n")
    forked = zygote.popen(
        [sys.executable, "-u", str(sleeper)], stdout=subprocess.PIPE, env=_env(), text=True, preload=LIGHT
    )
    assert isinstance(forked, zygote.ForkedProcess)
    assert forked.stdout is not None and forked.stdout.readline() == "up\n"
    assert forked.poll() is None
    try:
        forked.wait(timeout=0.2)
        raise AssertionError("wait returned while the program ran")
    except subprocess.TimeoutExpired:
        pass
    forked.send_signal(signal.SIGKILL)
    assert forked.wait(timeout=30) == -signal.SIGKILL
    with forked.stdout:
        assert forked.stdout.read() == ""


def test_another_environment_gets_another_zygote_and_other_programs_a_plain_subprocess(tmp_path: Path) -> None:
    script = tmp_path / "hub.py"
    script.write_text("import huggingface_hub.constants as c, sys\nprint(c.HF_HUB_OFFLINE)\n")
    online = {k: v for k, v in os.environ.items() if k != "HF_HUB_OFFLINE"}
    said = {
        name: zygote.run(
            [sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=120, preload=LIGHT
        ).stdout
        for name, env in (("offline", _env()), ("online", online))
    }
    assert said == {"offline": "True\n", "online": "False\n"}  # read at import, under each one's environment
    assert zygote._fingerprint(_env()) != zygote._fingerprint(online)
    assert zygote._fingerprint(_env(HF_LEROBOT_HOME="a")) == zygote._fingerprint(_env(HF_LEROBOT_HOME="b"))
    shell = zygote.run(["/bin/sh", "-c", "echo $0"], capture_output=True, text=True, timeout=30)
    assert shell.returncode == 0 and shell.stdout == "/bin/sh\n"


def test_a_console_script_runs_from_its_shebang(tmp_path: Path) -> None:
    """A console script (``#!`` this interpreter) runs as its own ``__main__``, its exit code the program's."""
    tool = tmp_path / "tool"
    tool.write_text(
        f"#!{sys.executable}\nimport sys\nif __name__ == '__main__':\n    sys.exit(sys.argv[1:] == ['x'])\n"
    )
    # (the exit code: 1 given x, else 0)
    tool.chmod(0o755)
    forked = zygote.popen([str(tool), "x"], env=_env(), preload=LIGHT)
    assert isinstance(forked, zygote.ForkedProcess) and forked.wait(timeout=120) == 1
    assert zygote.run([str(tool)], env=_env(), timeout=120, preload=LIGHT).returncode == 0


def test_a_program_ends_as_the_interpreter_ends_it(tmp_path: Path) -> None:
    """An uncaught exception: its traceback and exit code 1; atexit handlers and non-daemon threads still run
    (the child leaves by os._exit only after them)."""
    script = tmp_path / "ending.py"
    script.write_text(
        "import atexit, sys, threading, time\n"
        "atexit.register(lambda: print('atexit ran', flush=True))\n"
        "threading.Thread(target=lambda: (time.sleep(0.3), print('thread ended', flush=True))).start()\n"
        "raise ValueError('the cause')\n"
    )
    done = zygote.run([sys.executable, str(script)], env=_env(), capture_output=True, text=True, preload=LIGHT)
    assert done.returncode == 1 and done.stderr.strip().endswith("ValueError: the cause"), done.stderr
    assert done.stdout.splitlines() == ["thread ended", "atexit ran"]
    fresh = subprocess.run([sys.executable, str(script)], env=_env(), capture_output=True, text=True)
    assert (fresh.returncode, fresh.stdout) == (done.returncode, done.stdout)  # as a fresh interpreter


def test_relative_paths_are_the_childs(tmp_path: Path) -> None:
    """``python script.py`` with cwd=FOLDER runs FOLDER/script.py, as a fresh interpreter started there does."""
    (tmp_path / "here.py").write_text("import os, sys\nprint(sys.argv[0], os.getcwd())\n")
    done = zygote.run(
        [sys.executable, "here.py"], cwd=tmp_path, env=_env(), capture_output=True, text=True, preload=LIGHT
    )
    assert done.returncode == 0 and done.stdout == f"here.py {tmp_path}\n", done.stderr
    assert zygote._plan([sys.executable, "here.py"], str(tmp_path / "elsewhere")) is None  # no such script there
    assert zygote._plan(["python3", "here.py"], str(tmp_path)) is None  # a name on PATH: a plain subprocess


def test_every_process_of_the_run_is_offline_on_a_hugging_face_home_of_its_own() -> None:
    """tests/conftest.py: the run's HF_HOME is a folder of its own (not the user's cache, their tokens, their
    weights), the hub is off, and a program a test starts sees the same (the zygotes' fingerprint stays one)."""
    import huggingface_hub.constants as hub

    home = Path(os.environ["HF_HOME"])
    assert home == Path(os.environ["MAGVLA_TEST_HF_HOME"]) and home.is_dir() and home.name.startswith("magvla-test-hf-")
    assert home != Path.home() / ".cache" / "huggingface" and str(home) == hub.HF_HOME and hub.HF_HUB_OFFLINE
    script = "import huggingface_hub.constants as c; print(c.HF_HOME, c.HF_HUB_OFFLINE)"
    done = zygote.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, preload=LIGHT)
    assert done.returncode == 0 and done.stdout.split() == [str(home), "True"], done.stderr


def test_every_process_of_the_run_keeps_its_temp_files_in_the_runs_folder() -> None:
    """tests/conftest.py: the temp folder of this process and of a program a test starts is the run's own (removed
    when the run ends), so what LeRobot leaves in a temp folder does not pile up in /tmp."""
    import tempfile

    folder = os.environ["MAGVLA_TEST_TMPDIR"]
    assert Path(folder).name.startswith("magvla-test-tmp-") and Path(folder).is_dir()
    assert tempfile.gettempdir() == folder == os.environ["TMPDIR"]
    script = "import tempfile; print(tempfile.gettempdir())"
    done = zygote.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, preload=LIGHT)
    assert done.returncode == 0 and done.stdout.strip() == folder, done.stderr
