"""The ``magvla`` command line: thin over ``magvla_data`` and ``magvla_model``."""

from __future__ import annotations

import functools
import sys
from collections.abc import Sequence
from typing import Annotated, Any

import click
import typer
from typer._click import exceptions as _typer_click

from cli import (
    dataset,
    demo,
    episodes,
    errors,
    evaluate,
    export,
    inspect,
    labels,
    lerobot_import,
    push,
    record,
    report,
    review,
    rig,
    rollout,
    select,
    sim,
    train,
)
from cli.errors import classify

# typer >= 0.29 parses with its own copy of click (pinned in pyproject.toml); errors are its classes
_USAGE_ERRORS = (click.UsageError, _typer_click.UsageError)
_CLICK_ERRORS = (click.ClickException, _typer_click.ClickException)
_ABORTS = (click.exceptions.Abort, typer.Abort)
_NO_ARGS = _typer_click.NoArgsIsHelpError

app = typer.Typer(
    name="magvla",
    help=(
        "magvla turns teleoperated sessions of a bimanual magnetic microrobot rig (two magnets on two Sensapex "
        "manipulators, two Geomagic Touch devices, a top-down microscope) into a trained Mag-VLA policy. "
        "No hardware? Everything runs on the built-in simulated rig."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _print_version(value: bool) -> None:
    if value:
        from magvla_data import __version__

        print(f"magvla {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option("--version", help="Print magvla's version and exit.", is_eager=True, callback=_print_version),
    ] = False,
) -> None:
    """magvla: recording, labels, datasets, training and control for bimanual magnetic microrobots."""


app.add_typer(sim.app, name="sim")
app.add_typer(rig.app, name="rig")
app.command("record")(record.record)
app.command("recover")(record.recover)
app.command("label-phases")(labels.label_phases)
app.command("import-lerobot")(lerobot_import.import_lerobot_command)
app.command("build-dataset")(dataset.build)
app.add_typer(episodes.app, name="episodes")
app.command("report")(report.report)
app.command("review")(review.review)
app.command("push")(push.push)
app.command("inspect")(inspect.inspect)
app.command("train")(train.train)
app.command("evaluate")(evaluate.evaluate)
app.command("replay")(rollout.replay)
app.command("rollout")(rollout.rollout)
app.command("select")(select.select)
app.command("export")(export.export)
app.command("demo")(demo.demo)


def _keep_examples(command: Any) -> None:
    """Keep indented example lines of every help text as written (click would rewrap them into one paragraph)."""
    if command.help:
        paragraphs = command.help.split("\n\n")
        command.help = "\n\n".join(
            "\b\n" + p if any(line.startswith("  ") for line in p.splitlines()[1:]) else p for p in paragraphs
        )
    for sub in getattr(command, "commands", {}).values():
        _keep_examples(sub)


def one_line(exc: Exception) -> str:
    """A click usage error as one line naming the command and the option, with the valid choices."""
    text = exc.format_message() if hasattr(exc, "format_message") else str(exc)
    message = " ".join(part.strip() for part in text.splitlines() if part.strip()).replace("Value error, ", "")
    ctx = getattr(exc, "ctx", None)
    where = ctx.command_path if ctx is not None else "magvla"
    return f"{where}: {message} (see {where} --help)"


@functools.cache
def command() -> Any:
    """The click command of ``app``, built once a process (typer derives it from every command's signature and
    type hints; a process that runs several command lines, as the tests do, reuses it)."""
    built = typer.main.get_command(app)
    _keep_examples(built)
    return built


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; every error is one line on stderr, with the exit code of its cause (cli/errors.py)."""
    errors.command_line = list(argv) if argv is not None else sys.argv[1:]
    try:
        code = command().main(args=list(argv) if argv is not None else None, prog_name="magvla", standalone_mode=False)
    except _NO_ARGS as exc:  # bare `magvla` or `magvla sim`: the help, as click would show it
        print(exc.format_message())
        code = 2
    except _USAGE_ERRORS as exc:
        print(f"magvla: error: {one_line(exc)}", file=sys.stderr)
        code = 2
    except _CLICK_ERRORS as exc:
        print(f"magvla: error: {one_line(exc)}", file=sys.stderr)
        code = exc.exit_code
    except _ABORTS:
        print("magvla: aborted", file=sys.stderr)
        code = 130
    except Exception as exc:  # outside a command's own handling (cli/errors.py): by cause, a bug by default
        code = classify(exc).exit_code
    if argv is not None:
        return int(code or 0)
    sys.exit(int(code or 0))


if __name__ == "__main__":
    main()
