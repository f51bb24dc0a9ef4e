"""Python programs the tests start (LeRobot's console scripts, ``python -m ...``), forked from a process that has
imported their heaviest dependencies once.

    run(cmd, ...)    as ``subprocess.run``     popen(cmd, ...)    as ``subprocess.Popen`` (poll, wait, kill, ...)
    with as_subprocess(): ...    ``import subprocess`` in the block gets run and Popen from here (a benchmark
                                 script run in the test's process, tests/test_benchmarks.py)

A LeRobot console script spends ~5 s of CPU importing torch, torchvision, transformers and peft before it does
anything, and the suite starts a dozen of them on two cores. Here a zygote process (``tests/zygote_server.py``)
imports those once per test process; each program is a child forked from it that then runs as a fresh interpreter
would: its own pid, argv, working folder, environment, descriptors, signals and exit code (a kill -9 is a kill -9),
importing LeRobot and magvla itself, so what LeRobot reads from the environment at import (HF_LEROBOT_HOME) is the
program's. Only the modules named in PRELOAD were imported under the zygote's environment: a program whose
environment differs from it in a variable such modules may read at import (PREFIXES) gets a zygote of its own, and
a command that is not a Python program of this interpreter (or passes interpreter options other than -u) runs as
an ordinary subprocess, as does every command when MAGVLA_TEST_NO_ZYGOTE is set.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import types
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

ROOT = Path(__file__).resolve().parents[1]
SERVER = ROOT / "tests" / "zygote_server.py"
PRELOAD = ("torch", "torchvision", "transformers", "peft", "pandas", "av")  # ~5 s of a LeRobot tool's ~6.5 s of imports
PRELOAD += ("diffusers.optimization",)  # what lerobot.optim imports where diffusers is installed (lerobot[diffusion])
# environment variables that the preloaded modules (or the interpreter itself) may read when imported: a program
# whose values differ from a zygote's gets another zygote. HF_LEROBOT_* is read by LeRobot, imported by the child.
PREFIXES = ("HF_", "HUGGINGFACE", "TRANSFORMERS", "TORCH", "PYTORCH", "PEFT", "ACCELERATE", "SAFETENSORS", "OMP_")
PREFIXES += ("MKL", "OPENBLAS", "CUDA", "NVIDIA", "TOKENIZERS", "PYTHON", "LD_", "XDG_", "HOME", "TMPDIR")
PREFIXES += ("LANG", "LC_")
MAY_DIFFER = {"HF_LEROBOT_HOME", "HF_LEROBOT_CALIBRATION", "PYTHONUNBUFFERED", "PYTHONFAULTHANDLER"}
MAX_ZYGOTES = 3  # per test process; further environments run as ordinary subprocesses
_POPEN = subprocess.Popen  # the real one, whoever replaces the module's attribute (tests/test_benchmarks.py)

_zygotes: dict[tuple[tuple[str, ...], tuple[tuple[str, str], ...]], _Zygote] = {}
_lock = threading.Lock()


def _fingerprint(env: dict[str, str]) -> tuple[tuple[str, str], ...]:
    return tuple(sorted((k, v) for k, v in env.items() if k.startswith(PREFIXES) and k not in MAY_DIFFER))


def _plan(cmd: list[str], cwd: str) -> dict[str, Any] | None:
    """How the zygote would run ``cmd`` in ``cwd`` (script or module, argv, -u), or None when it cannot. Relative
    paths are the child's: relative to ``cwd`` (the child runs the script from there, as given, as a fresh
    interpreter started there would)."""
    exe = os.path.realpath(sys.executable)
    head, *rest = cmd

    def at(path: str) -> str:
        return os.path.join(cwd, path)  # (an absolute path stays as it is)

    if "/" in head and os.path.realpath(at(head)) == exe:
        unbuffered = False
        while rest and rest[0] == "-u":
            unbuffered, rest = True, rest[1:]
        if rest[:1] == ["-m"] and len(rest) >= 2:
            return {"script": None, "module": rest[1], "argv": [rest[1], *rest[2:]], "unbuffered": unbuffered}
        if rest and not rest[0].startswith("-") and os.path.isfile(at(rest[0])):
            return {"script": rest[0], "module": None, "argv": rest, "unbuffered": unbuffered}
        return None
    if "/" not in head:  # a name found on PATH: left to subprocess
        return None
    try:
        with open(at(head), "rb") as f:
            first = f.readline(256)
    except OSError:
        return None
    if not first.startswith(b"#!") or os.path.realpath(first[2:].strip().decode(errors="replace")) != exe:
        return None
    return {"script": head, "module": None, "argv": [head, *rest], "unbuffered": False}


class _Zygote:
    def __init__(self, env: dict[str, str], preload: tuple[str, ...]) -> None:
        self.folder = tempfile.mkdtemp(prefix="magvla-zygote-")
        atexit.register(shutil.rmtree, self.folder, True)
        self.path = os.path.join(self.folder, "socket")
        self.process = _POPEN(
            [sys.executable, str(SERVER), self.path, *preload],
            env={k: v for k, v in env.items() if k not in MAY_DIFFER},
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            cwd=ROOT,
        )
        assert self.process.stdout is not None
        if self.process.stdout.readline() != b"ready\n":
            raise RuntimeError("the zygote did not start")
        atexit.register(self.close)

    def close(self) -> None:
        """End the zygote (its stdin closes) and reap it, so that its CPU time and its children's count as this
        process's (``time make unit``)."""
        assert self.process.stdin is not None
        self.process.stdin.close()
        try:
            self.process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()

    def fork(self, request: dict[str, Any], fds: list[int]) -> tuple[socket.socket, int]:
        conn = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        conn.connect(self.path)
        socket.send_fds(conn, [json.dumps(request).encode()], fds)
        reply = conn.recv(4096)
        if not reply:
            conn.close()
            raise RuntimeError("the zygote went away")
        return conn, int(json.loads(reply)["pid"])


class ForkedProcess:
    """A program forked from a zygote, as a ``subprocess.Popen`` (pid, poll, wait, communicate, send_signal, kill,
    terminate, returncode, stdin/stdout/stderr for PIPE)."""

    def __init__(self, args: list[str], conn: socket.socket, pid: int, pipes: dict[str, IO[Any] | None]) -> None:
        self.args, self.pid, self.returncode = args, pid, None
        self._conn = conn
        self.stdin, self.stdout, self.stderr = pipes["stdin"], pipes["stdout"], pipes["stderr"]

    def _ended(self, timeout: float | None) -> bool:
        if self.returncode is not None:
            return True
        import select

        if not select.select([self._conn], [], [], timeout)[0]:
            return False
        reply = self._conn.recv(4096)
        self._conn.close()
        if not reply:
            raise RuntimeError(f"the zygote went away while {self.args[0]} ran")
        self.returncode = int(json.loads(reply)["returncode"])
        return True

    def poll(self) -> int | None:
        self._ended(0)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if not self._ended(timeout):
            raise subprocess.TimeoutExpired(self.args, timeout or 0)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        import signal

        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        import signal

        self.send_signal(signal.SIGKILL)

    def communicate(self, input: Any = None, timeout: float | None = None) -> tuple[Any, Any]:  # noqa: A002
        """Both outputs read to their end (threads), then the exit awaited; stdin gets ``input`` and is closed."""
        results: dict[str, Any] = {}
        threads = [
            threading.Thread(target=lambda n=name, s=stream: results.__setitem__(n, s.read()), daemon=True)
            for name, stream in (("stdout", self.stdout), ("stderr", self.stderr))
            if stream is not None
        ]
        for t in threads:
            t.start()
        if self.stdin is not None:
            if input is not None:
                self.stdin.write(input)
            self.stdin.close()
        for t in threads:
            t.join(timeout)
            if t.is_alive():
                raise subprocess.TimeoutExpired(self.args, timeout or 0)
        self.wait(timeout)
        return results.get("stdout"), results.get("stderr")

    def __enter__(self) -> ForkedProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        for stream in (self.stdin, self.stdout, self.stderr):
            if stream is not None:
                stream.close()
        self.wait()


def _descriptor(spec: Any, default: int, mode: str, text: bool) -> tuple[int, IO[Any] | None, list[int]]:
    """(the child's descriptor, our end of a PIPE, descriptors to close once sent) for one of stdin/out/err."""
    if spec is None:
        return default, None, []
    if spec == subprocess.DEVNULL:
        fd = os.open(os.devnull, os.O_RDWR)
        return fd, None, [fd]
    if spec == subprocess.PIPE:
        read, write = os.pipe()
        ours, theirs = (write, read) if mode == "w" else (read, write)
        return theirs, os.fdopen(ours, mode + ("" if text else "b")), [theirs]
    return (spec if isinstance(spec, int) else spec.fileno()), None, []


def popen(
    cmd: list[Any],
    *,
    stdin: Any = None,
    stdout: Any = None,
    stderr: Any = None,
    cwd: Any = None,
    env: dict[str, str] | None = None,
    text: bool = False,
    start_new_session: bool = False,
    preload: tuple[str, ...] = PRELOAD,
) -> ForkedProcess | subprocess.Popen[Any]:
    """``cmd`` forked from the zygote for its environment (module docstring), else ``subprocess.Popen``.
    ``preload``: what that zygote imports (another set, another zygote: tests/test_zygote.py's light one)."""
    args = [os.fspath(a) for a in cmd]
    env = dict(os.environ if env is None else env)
    cwd = os.path.abspath(cwd or os.getcwd())
    plan = None if os.environ.get("MAGVLA_TEST_NO_ZYGOTE") else _plan(args, cwd)

    def plain() -> subprocess.Popen[Any]:
        return _POPEN(
            args, stdin=stdin, stdout=stdout, stderr=stderr, cwd=cwd, env=env, text=text,
            start_new_session=start_new_session,
        )  # fmt: skip

    if plan is None or stderr == subprocess.STDOUT:
        return plain()
    key = (preload, _fingerprint(env))
    with _lock:
        zygote = _zygotes.get(key)
        if zygote is None and len(_zygotes) < MAX_ZYGOTES:
            zygote = _zygotes[key] = _Zygote(env, preload)
    if zygote is None:
        return plain()
    fds, pipes, close = [], {}, []
    for name, spec, default, mode in (("stdin", stdin, 0, "w"), ("stdout", stdout, 1, "r"), ("stderr", stderr, 2, "r")):
        fd, pipe, to_close = _descriptor(spec, default, mode, text)
        fds.append(fd)
        pipes[name] = pipe
        close += to_close
    request = {**plan, "cwd": cwd, "env": env, "new_session": start_new_session}
    try:
        conn, pid = zygote.fork(request, fds)
    finally:
        for fd in close:
            os.close(fd)
    return ForkedProcess(args, conn, pid, pipes)


def run(
    cmd: list[Any],
    *,
    capture_output: bool = False,
    timeout: float | None = None,
    check: bool = False,
    input: Any = None,  # noqa: A002
    stdin: Any = None,
    stdout: Any = None,
    stderr: Any = None,
    **kwargs: Any,
) -> subprocess.CompletedProcess[Any]:
    """As ``subprocess.run``, over ``popen``."""
    if capture_output:
        stdout = stderr = subprocess.PIPE
    if input is not None:
        stdin = subprocess.PIPE
    process = popen(cmd, stdin=stdin, stdout=stdout, stderr=stderr, **kwargs)
    try:
        out, err = process.communicate(input, timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
        raise
    result = subprocess.CompletedProcess(process.args, process.returncode, out, err)
    if check:
        result.check_returncode()
    return result


@contextlib.contextmanager
def as_subprocess() -> Iterator[None]:
    """While the block runs, ``import subprocess`` gives a copy of the module whose ``run`` and ``Popen`` are this
    module's (what was imported before keeps the real one)."""
    shim = types.ModuleType("subprocess", subprocess.__doc__)
    shim.__dict__.update({k: v for k, v in vars(subprocess).items() if not k.startswith("__")})
    shim.run, shim.Popen = run, popen  # type: ignore[attr-defined]
    saved = sys.modules["subprocess"]
    sys.modules["subprocess"] = shim
    try:
        yield
    finally:
        sys.modules["subprocess"] = saved
