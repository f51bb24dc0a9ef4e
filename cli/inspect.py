"""``magvla inspect``: look at a raw or a dataset episode in Rerun."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from cli.errors import UserError, user_errors
from magvla_data.inspect import inspect as inspect_episode


@user_errors
def inspect(
    path: Annotated[Path, typer.Argument(help="A raw session folder, an episode .mcap file, or a dataset split.")],
    episode: Annotated[int, typer.Option(help="Episode index (in the session, or in the dataset split).")] = 0,
    save: Annotated[
        Path | None, typer.Option(help="Write a Rerun recording (.rrd) instead of opening a viewer.")
    ] = None,
    spawn: Annotated[bool, typer.Option(help="Open the Rerun viewer.")] = False,
    serve: Annotated[bool, typer.Option(help="Serve a web viewer (for remote machines).")] = False,
) -> None:
    """Show one episode in Rerun: the microscope video (compressed), both arms over time and as 2-D
    trajectories, haptic inputs or actions, the phase timeline (labels, and ground truth in simulated sessions)
    and the prompt, in a layout made for a first look. Works headless with --save.

    Examples:
      magvla inspect RAW --episode 0 --save raw0.rrd
      magvla inspect DS/test --episode 0 --spawn
    """
    chosen = sum(bool(x) for x in (save, spawn, serve))
    if chosen != 1:
        raise UserError("choose exactly one of --save FILE.rrd, --spawn, --serve")
    if save is not None and save.suffix != ".rrd":
        raise UserError(f"{save}: Rerun recordings end in .rrd")
    if save is not None and not save.parent.exists():
        raise UserError(f"{save.parent}: directory does not exist")
    if save is not None and save.is_dir():
        raise UserError(f"{save}: is a directory; give a file name ending in .rrd")
    kind, problems = inspect_episode(path, episode, save=save, spawn=spawn, serve=serve)
    for problem in problems:
        print(f"magvla: warning: {path} episode {episode}: damaged: {problem}", file=sys.stderr)
    if save is not None:
        print(f"{save}: {kind} episode {episode} of {path}; open it with: rerun {save}")
