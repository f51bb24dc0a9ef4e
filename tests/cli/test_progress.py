"""The shared progress bars (cli/progress.py): silent off a terminal, and ``magvla train``'s view of a real run."""

import io
import re
from dataclasses import replace
from pathlib import Path

from rich.console import Console

from cli.progress import TrainBar, progress_bar
from magvla_model.presets import get_preset
from magvla_model.train import train


def _console(terminal: bool) -> tuple[Console, io.StringIO]:
    out = io.StringIO()
    return Console(file=out, force_terminal=terminal, width=100), out


def test_a_bar_draws_only_on_a_terminal() -> None:
    for terminal in (False, True):
        console, out = _console(terminal)
        with progress_bar(console, "[bold]building[/]", "{task.completed}/{task.total} frames", remaining=True) as bar:
            task = bar.add_task("build", total=10)
            bar.update(task, completed=10)
        assert ("10/10 frames" in out.getvalue()) is terminal
    console, out = _console(True)
    with progress_bar(console, enabled=False) as bar:  # asked for no progress
        bar.add_task("x", total=1)
    assert out.getvalue() == ""


def test_train_reports_every_step_and_validation_through_its_callback(sim_ds: Path, tmp_path: Path) -> None:
    preset = get_preset("cpu-tiny")
    cfg = replace(preset.train, steps=3, batch_size=2, micro_batch=2, eval_every=2, save_every=3, val_samples=4)
    console, out = _console(True)
    seen: list[tuple] = []

    class Recording(TrainBar):
        def on_start(self, total_steps: int, start_step: int) -> None:
            seen.append(("start", total_steps, start_step))
            super().on_start(total_steps, start_step)

        def on_step(self, done_steps: int, loss: float) -> None:
            seen.append(("step", done_steps))
            super().on_step(done_steps, loss)

        def on_end(self) -> None:
            seen.append(("end",))
            super().on_end()

    result, _ = train(sim_ds, tmp_path / "RUN", preset.policy, cfg, callback=Recording(console))
    assert seen == [("start", 3, 0), ("step", 1), ("step", 2), ("step", 3), ("end",)]
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", out.getvalue())  # without the terminal's styles
    assert "step 2: val loss" in text and "step 3: val loss" in text  # validations at 2 and at the end
    assert "3/3 steps" in text and f"loss {result.final_train_loss:.4f}" in text
