"""``magvla import-lerobot``: a LeRobot dataset of magvla's robots (LeRobot's dagger corrections) as a session."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from cli.config_options import config_options
from cli.errors import user_errors
from cli.progress import progress_bar
from magvla_data.dataset.lerobot_import import ImportConfig, import_lerobot


@user_errors
@config_options(ImportConfig)
def import_lerobot_command(
    dataset: Annotated[Path, typer.Argument(help="The LeRobot dataset's folder (its --dataset.root).")],
    out: Annotated[Path, typer.Option("--out", help="The session folder to write (created, or appended to).")],
    config: ImportConfig,
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON summary on stdout.")] = False,
) -> None:
    """Import a LeRobot dataset recorded on magvla's robots (lerobot-record, or lerobot-rollout's dagger, sentry
    and highlight on magvla_sim or magvla_rig) as a raw session: one episode per LeRobot episode, or, where the
    dataset has LeRobot's intervention column (dagger), one intervention episode per correction. Each gets the
    microscope frames, both arms' positions and the commands at the dataset's timestamps; label-phases,
    build-dataset and train then take it like a session magvla recorded (intervention episodes go to train).

    Examples:
      magvla import-lerobot DAGGER --out RAW2 --task B
      magvla import-lerobot LR --out RAW3 --task A --rig-config rig.yaml --all-frames
    """
    console = Console(stderr=True)
    with progress_bar(console) as progress:
        bar = progress.add_task("importing", total=None)
        summary = import_lerobot(
            dataset,
            out,
            config,
            on_start=lambda n: progress.update(bar, total=n),
            on_episode=lambda: progress.advance(bar),
        )
    if as_json:
        print(json.dumps(summary))
        return
    for e in summary["episodes"]:
        kind = "intervention" if e["intervention"] else "episode"
        print(f"{out}: episode {e['episode']}: {kind}, {e['frames']} frames (LeRobot episode {e['lerobot_episode']})")
    for s in summary["skipped"]:
        print(f"skipped: LeRobot episode {s['lerobot_episode']}, rows {s['rows'][0]}-{s['rows'][1]}: {s['why']}")
    print(f"{len(summary['episodes'])} episode(s) imported into {out}")
