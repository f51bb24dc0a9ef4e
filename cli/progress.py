"""Progress bars for every command: on stderr, shown only on a terminal (pipes, CI logs and ``--json`` stay clean).

progress_bar(console)                                   rich's default columns (description, bar, %, time left)
progress_bar(console, "[bold]building[/]", "{task.completed}/{task.total} frames", remaining=True)
TrainBar(console)                                       ``magvla train``: steps, loss, validation lines
"""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, ProgressColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn


def progress_bar(
    console: Console,
    title: str | None = None,
    counter: str | None = None,
    *,
    elapsed: bool = False,
    remaining: bool = False,
    transient: bool = True,
    enabled: bool = True,
) -> Progress:
    """A bar with a title and a counter (rich markup with ``{task.*}`` fields), or rich's default columns.

    Args:
        console: Where it draws (the commands' stderr console); nothing is drawn unless it is a terminal.
        title: Text before the bar; None for rich's default columns.
        counter: Text after the bar.
        elapsed: Show the time since the start.
        remaining: Show the estimated time left.
        transient: Remove the bar when done.
        enabled: False draws nothing (e.g. a caller that was asked for no progress).
    """
    disable = not (enabled and console.is_terminal)
    if title is None:
        return Progress(console=console, transient=transient, disable=disable)
    columns: list[ProgressColumn] = [TextColumn(title), BarColumn()]
    if counter is not None:
        columns.append(TextColumn(counter))
    if elapsed:
        columns.append(TimeElapsedColumn())
    if remaining:
        columns.append(TimeRemainingColumn())
    return Progress(*columns, console=console, transient=transient, disable=disable)


class TrainBar:
    """``magvla train``'s view of a run (a ``magvla_model.train.TrainCallback``): a bar of steps with the loss,
    and one line per validation."""

    def __init__(self, console: Console, log_validation: bool = True) -> None:
        self.console = console
        self.log_validation = log_validation
        self.bar = progress_bar(
            console,
            "train",
            "{task.completed}/{task.total} steps  loss {task.fields[loss]}",
            elapsed=True,
            remaining=True,
            transient=False,
        )
        self.task: Any = None

    def on_start(self, total_steps: int, start_step: int) -> None:
        self.bar.start()
        self.task = self.bar.add_task("train", total=total_steps, completed=start_step, loss="-")

    def on_step(self, done_steps: int, loss: float) -> None:
        self.bar.update(self.task, completed=done_steps, loss=f"{loss:.4f}")

    def on_validation(self, record: dict[str, Any]) -> None:
        if self.log_validation:
            self.console.print(
                f"step {record['step']}: val loss {record['loss']:.4f}, RMSE {record['rmse_overall']:.2f} ticks, "
                f"phase acc {100 * record['phase_accuracy_overall']:.1f}%"
            )

    def on_end(self) -> None:
        self.bar.stop()

    def on_notice(self, message: str) -> None:
        self.console.print(f"warning: {message}", markup=False, highlight=False)
