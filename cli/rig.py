"""``magvla rig check``: bring-up of a real rig (imports the SDKs only when run)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from cli.errors import UserError, user_errors

app = typer.Typer(help="The lab rig: bring-up checks.", no_args_is_help=True)


def _summary(stats: dict) -> str:
    parts = []
    for key in ("read", None):
        s = stats.get(key) if key else stats
        if isinstance(s, dict) and "rate_hz" in s:
            parts.append(
                f"{s['rate_hz']:g} Hz, interval p50 {s['interval_ms_p50']:g} ms, jitter p99 {s['jitter_ms_p99']:g} ms"
            )
    for key in (
        "mode",
        "position_ticks",
        "position_mm",
        "buttons_seen",
        "dropped_frames",
        "device_minus_host_ms",
        "jog",
    ):
        if key in stats and stats[key] is not None:
            parts.append(f"{key} {stats[key]}")
    return "; ".join(parts)


@app.command("check")
@user_errors
def check(
    config: Annotated[Path, typer.Option(help="Rig config file (YAML or TOML), docs/examples/rig.yaml.")],
    seconds: Annotated[float, typer.Option(help="How long to read every device, s.")] = 3.0,
    jog: Annotated[
        bool, typer.Option(help="Also move each arm a little (+50 ticks in x and back), after you confirm.")
    ] = False,
    yes: Annotated[bool, typer.Option("--yes", help="Confirm the jog of both arms without asking.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
) -> None:
    """Bring-up check of the lab rig: open both uMp manipulators, both Touch devices and the camera, read each
    for a few seconds and print rates, jitter, positions, buttons, the camera mode and the clock offsets.

    Nothing moves unless --jog (a small move of each arm within its workspace and speed limits, confirmed
    per arm). Exit code 2 with one line per device that is missing or failed.

    Examples:
      magvla rig check --config rig.yaml
      magvla rig check --config rig.yaml --jog
    """
    from magvla_data.rig.check import JOG_TICKS, check_rig
    from magvla_data.rig.config import load_rig_config
    from magvla_data.rig.sensapex_uMp import HardwareSDKMissing

    if not (seconds > 0 and seconds <= 600):
        raise UserError(f"--seconds must be in (0, 600], got {seconds!r}")
    rig = load_rig_config(config)

    def confirm(arm: str) -> bool:
        if yes:
            return True
        if not sys.stdin.isatty() and sys.stdin.closed:
            return False
        return typer.confirm(f"jog the {arm} arm by {JOG_TICKS:g} ticks in x and back?", default=False, err=True)

    try:
        report = check_rig(rig, seconds=seconds, jog=confirm if jog else None)
    except HardwareSDKMissing as exc:
        raise UserError(str(exc)) from None
    if as_json:
        print(json.dumps(report.to_dict()))
    else:
        table = Table(title=f"Rig check ({config}, {seconds:g} s)")
        for col in ("device", "status", "measured"):
            table.add_column(col)
        for d in report.devices:
            table.add_row(d.name, "ok" if d.ok else "FAILED", _summary(d.stats) if d.ok else (d.error or ""))
        Console().print(table)
        print(f"clock: wall - master = {report.wall_minus_master_ns} ns (recorded with every episode)")
    if not report.ok:
        for d in report.devices:
            if not d.ok:
                error = d.error or "failed"
                where = "" if error.startswith(d.name.split(" ")[0]) else f"{d.name}: "
                print(f"magvla: error: {config}: {where}{error}", file=sys.stderr)
        raise typer.Exit(2)
