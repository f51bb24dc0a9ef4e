"""Kill -9 a real ``magvla train --resume`` at a list of exact moments, one after another, then let it finish.

    python tests/model/_kill_train.py DS RUN_FULL RUN_CUT ARGS_JSON

Each attempt is a real process forked from this one (the imports are paid once, by the reference run) that
runs the command line's ``main`` on ``train DS --out RUN --resume ARGS...``. Before it starts, the child wraps
one function of the training code so that its n-th call sends SIGKILL to the child itself: before the call,
after it, or halfway through the bytes it writes (a line or a file cut short). Nothing in magvla is changed for
this; the hook lives in the child only. RUN_FULL is trained first, in this process, with no kill, as the
reference. Prints one JSON line.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def _hook(module: Any, name: str, nth: int, when: str) -> None:
    """Wrap ``module.name`` so that its ``nth`` call (1-based) kills the process ``when`` (before/after/half)."""
    original = getattr(module, name)
    calls = [0]

    def wrapped(*args: Any, **kwargs: Any) -> Any:
        calls[0] += 1
        if calls[0] != nth:
            return original(*args, **kwargs)
        if when == "before":
            _die()
        if when == "half":  # write_atomic(path, data) / RunDir.log(record): half the bytes reach the disk
            if name == "log":
                line = json.dumps(args[1]) + "\n"
                with args[0].metrics_path.open("a") as f:
                    f.write(line[: len(line) // 2])
            else:
                from magvla_data.atomic import temp_name

                data = args[1].encode() if isinstance(args[1], str) else args[1]
                Path(temp_name(Path(args[0]), "tmp")).write_bytes(data[: len(data) // 2])
            _die()
        result = original(*args, **kwargs)
        _die()
        return result

    setattr(module, name, wrapped)


def moments() -> list[tuple[str, Callable[[], None]]]:
    """(what the run was doing, the hook), in the order a run that is killed and resumed reaches them."""
    import magvla_model.run_dir as run_dir
    import magvla_model.train as train
    import magvla_model.training_state as state
    from magvla_model.policy import MagVLAPolicy

    def at(module: Any, name: str, nth: int, when: str) -> Callable[[], None]:
        return lambda: _hook(module, name, nth, when)

    return [
        ("data loaded, nothing written yet", at(run_dir.RunDir, "create", 1, "before")),
        ("first checkpoint: tensors written, structure not yet", at(state, "write_atomic", 1, "after")),
        ("first checkpoint: structure file half written", at(state, "write_atomic", 2, "half")),
        ("first checkpoint: state whole, policy not yet", at(MagVLAPolicy, "save", 1, "before")),
        ("first checkpoint: folder complete, not yet renamed", at(run_dir, "replace_folder", 1, "before")),
        ("first checkpoint whole, loss plot not yet", at(run_dir, "loss_plot", 1, "before")),
        ("validation at step 3", at(train, "predict_split", 1, "before")),
        ("step 5's train line half written", at(run_dir.RunDir, "log", 2, "half")),
        ("checkpoint tensors half written", at(state, "write_atomic", 1, "half")),
        ("the last checkpoint about to be written", at(run_dir.RunDir, "checkpoint", 2, "before")),
        ("the last checkpoint whole", at(run_dir, "loss_plot", 1, "after")),
        ("all steps done, the final policy not yet", at(run_dir.RunDir, "finish", 1, "before")),
        ("the final policy being saved", at(MagVLAPolicy, "save", 1, "before")),
        ("the final policy saved, not yet renamed", at(run_dir, "replace_folder", 1, "before")),
        ("the summary half written", at(run_dir, "write_atomic", 3, "half")),
    ]


def _attempt(argv: list[str], hook: Callable[[], None] | None) -> int:
    """Run ``magvla ARGV`` in a forked child (with ``hook`` installed); its exit status as an exit code."""
    pid = os.fork()
    if pid == 0:
        code = 99
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            import torch

            torch.set_num_threads(1)
            if hook is not None:
                hook()
            from cli.main import main

            code = main(argv)
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


def main() -> None:
    ds, full, cut, extra = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]), json.loads(sys.argv[4])
    import torch

    torch.set_num_threads(1)  # one thread (OMP_NUM_THREADS=1 too): nothing of OpenMP's for a fork to inherit
    from cli.main import main as magvla

    # the reference, uninterrupted, in this process: it also pays every lazy import once, before any fork
    with open(os.devnull, "w") as quiet, contextlib.redirect_stdout(quiet), contextlib.redirect_stderr(quiet):
        report: dict[str, Any] = {"reference": magvla(["train", str(ds), "--out", str(full), *extra])}
    argv = ["train", str(ds), "--out", str(cut), "--resume", *extra]
    report["attempts"] = [(name, _attempt(argv, hook)) for name, hook in moments()]
    report["final"] = _attempt(argv, None)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
