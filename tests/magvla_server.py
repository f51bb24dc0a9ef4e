"""``magvla`` commands of a shell script run in the test's process: the benchmark pipelines at toy size.

A pipeline script (benchmarks/*_sim.sh) runs ``$MAGVLA ARGS`` dozens of times; a fresh interpreter spends 3-5 s of
CPU a command importing torch before it does a second of work. ``in_process_magvla()`` starts a server on a UNIX
socket in this process and gives the command line of a client (stdlib only: it starts in milliseconds) that sends
its arguments and working folder there; the server runs each command as the console script would
(``cli.main.main``, one at a time) and the client prints its stdout and stderr and exits with its code. So the script,
its loops, its redirections and its file names run as written, over magvla's own code.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

CLIENT = """
import json, os, socket, sys
s = socket.socket(socket.AF_UNIX)
s.connect(os.environ["MAGVLA_SERVER"])
s.sendall(json.dumps({"argv": sys.argv[1:], "cwd": os.getcwd()}).encode() + b"\\n")
reply = json.loads(s.makefile("rb").readline())
sys.stdout.write(reply["stdout"]); sys.stderr.write(reply["stderr"])
sys.exit(reply["code"])
"""


def _serve(listener: socket.socket, lock: threading.Lock, log: list[list[str]]) -> None:
    from tests.reliability.campaign import run_in_process

    while True:
        try:
            conn, _ = listener.accept()
        except OSError:  # closed: the block ended
            return
        with conn, lock:
            request = json.loads(conn.makefile("rb").readline())
            log.append(request["argv"])
            before = os.getcwd()
            os.chdir(request["cwd"])
            try:
                code, out, err = run_in_process(request["argv"])
            finally:
                os.chdir(before)
            conn.sendall(json.dumps({"code": code, "stdout": out, "stderr": err}).encode() + b"\n")


@contextlib.contextmanager
def in_process_magvla(folder: Path) -> Iterator[tuple[dict[str, str], list[list[str]]]]:
    """(environment for the script: ``MAGVLA`` the client's command line, ``MAGVLA_SERVER`` the socket; the argv
    of every command served, in order) while the block runs."""
    path = folder / "magvla.sock"
    client = folder / "magvla_client.py"
    client.write_text(CLIENT)
    listener = socket.socket(socket.AF_UNIX)
    listener.bind(str(path))
    listener.listen(4)
    log: list[list[str]] = []
    thread = threading.Thread(target=_serve, args=(listener, threading.Lock(), log), daemon=True)
    thread.start()
    try:
        yield {"MAGVLA": f"{sys.executable} -S {client}", "MAGVLA_SERVER": str(path)}, log
    finally:
        with contextlib.suppress(OSError):
            listener.shutdown(socket.SHUT_RDWR)  # wakes the accept
        listener.close()
        thread.join(timeout=5)
