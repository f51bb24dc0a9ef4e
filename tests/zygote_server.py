"""The zygote's process (``tests/zygote.py``): imports the modules in argv[2:], then forks a child per request.

    python tests/zygote_server.py SOCKET MODULE...

A request (one SOCK_SEQPACKET message on SOCKET, with its stdin, stdout and stderr as file descriptors) names a
Python program as the interpreter would run it: a script's path or a module (``-m``), its argv, working folder and
environment. The child takes those, resets the signals the interpreter would have, runs the program at the top
level of this file and ends as a fresh interpreter would: its exit code, or a traceback and 1, atexit and
non-daemon threads included (then ``os._exit``: ``_end``). The caller gets {"pid": ...} at once and
{"returncode": ...} (negative: the signal) when the child has ended. The zygote ends when its stdin closes (the
test process went away). Standard library only.
"""

from __future__ import annotations

import contextlib
import json
import os
import selectors
import signal
import socket
import sys
import warnings
from typing import Any


def _serve(path: str) -> tuple[dict[str, Any], list[int]]:
    """Answer requests until stdin closes (then exit); in a forked child, return its request and descriptors."""
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    listener.bind(path)
    listener.listen(16)
    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ, "accept")
    sel.register(sys.stdin.fileno(), selectors.EVENT_READ, "stdin")
    # torch's and OpenCV's idle native threads make Python 3.12 warn at every fork; the child gets only this thread,
    # as it would by starting afresh (no pool of theirs has run here: nothing was computed)
    warnings.filterwarnings("ignore", r"This process \(pid=\d+\) is multi-threaded", DeprecationWarning)
    fork_warning = warnings.filters[0]
    print("ready", flush=True)
    waiting: dict[int, tuple[int, socket.socket]] = {}  # pidfd -> (pid, the caller's connection)
    while True:
        for key, _ in sel.select():
            if key.data == "stdin":
                if not os.read(key.fd, 4096):
                    sys.exit(0)
            elif key.data == "accept":
                conn, _ = listener.accept()
                message, fds, _, _ = socket.recv_fds(conn, 1 << 20, 3)
                pid = os.fork()
                if pid == 0:
                    warnings.filters.remove(fork_warning)
                    sel.close()
                    listener.close()
                    for pidfd, (_, other) in waiting.items():
                        os.close(pidfd)
                        other.close()
                    conn.close()
                    return json.loads(message), fds
                for fd in fds:
                    os.close(fd)
                pidfd = os.pidfd_open(pid)
                waiting[pidfd] = (pid, conn)
                sel.register(pidfd, selectors.EVENT_READ, "exit")
                conn.send(json.dumps({"pid": pid}).encode())
            else:  # a child ended: reap it, tell its caller
                pid, conn = waiting.pop(key.fd)
                sel.unregister(key.fd)
                os.close(key.fd)
                _, status = os.waitpid(pid, 0)
                with contextlib.suppress(OSError):  # the caller went away
                    conn.send(json.dumps({"returncode": os.waitstatus_to_exitcode(status)}).encode())
                conn.close()


def _become(request: dict[str, Any], fds: list[int]) -> None:
    """This child as the program's fresh interpreter: its descriptors, signals, folder, environment, argv, path."""
    for target, fd in enumerate(fds):
        os.dup2(fd, target)
        if fd > 2:
            os.close(fd)
    if request["new_session"]:
        os.setsid()
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for name in ("SIGTERM", "SIGCHLD", "SIGHUP", "SIGQUIT", "SIGUSR1", "SIGUSR2", "SIGALRM"):
        signal.signal(getattr(signal, name), signal.SIG_DFL)
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    unbuffered = request["unbuffered"] or bool(os.environ.get("PYTHONUNBUFFERED"))
    sys.stdin = sys.__stdin__ = open(0, encoding="utf-8", closefd=False)  # noqa: SIM115
    sys.stdout = sys.__stdout__ = open(1, "w", encoding="utf-8", closefd=False, buffering=1 if unbuffered else -1)  # noqa: SIM115
    sys.stderr = sys.__stderr__ = open(2, "w", encoding="utf-8", errors="backslashreplace", closefd=False, buffering=1)  # noqa: SIM115
    for name in ("numpy", "torch"):  # a fresh interpreter's generators are seeded from the OS, not the zygote's
        module = sys.modules.get(name)
        if module is not None:
            module.random.seed() if name == "numpy" else module.seed()
    sys.argv = list(request["argv"])
    sys.path[0] = os.path.dirname(os.path.realpath(request["script"])) if request["script"] else os.getcwd()


def _run(request: dict[str, Any]) -> int:
    """The program, to its end; its exit code (a traceback printed and 1 for an exception, as the interpreter)."""
    import runpy

    try:
        if request["script"]:
            runpy.run_path(request["script"], run_name="__main__")
        else:
            runpy.run_module(request["module"], run_name="__main__", alter_sys=True)
    except SystemExit as exit_:
        if exit_.code is None or isinstance(exit_.code, int):
            return exit_.code or 0
        print(exit_.code, file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        sys.excepthook(*sys.exc_info())
        return -signal.SIGINT
    except BaseException:
        sys.excepthook(*sys.exc_info())
        return 1
    return 0


def _end(code: int) -> None:
    """End as the interpreter would (non-daemon threads joined, atexit handlers run, output flushed), then leave
    by ``os._exit``: the interpreter's own teardown would touch every object the zygote imported, copying each page
    it shares with the zygote (``magvla --version`` forked took 2.2 s that way, against 0.9 s started fresh)."""
    import atexit
    import threading

    for thread in threading.enumerate():
        if thread is not threading.main_thread() and not thread.daemon:
            thread.join()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    if code == -signal.SIGINT:  # as the interpreter after an uncaught KeyboardInterrupt: killed by SIGINT
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGINT)
    os._exit(code & 0xFF)


if __name__ == "__main__":
    import gc

    for module_name in sys.argv[2:]:
        with contextlib.suppress(ImportError):
            __import__(module_name)
    gc.freeze()  # what the zygote imported stays out of the children's collections (their pages stay shared)
    request, descriptors = _serve(sys.argv[1])
    _become(request, descriptors)
    del descriptors
    _end(_run(request))
