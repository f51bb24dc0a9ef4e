"""``magvla record`` and ``magvla recover``: crash-safe teleoperation recording."""

from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import asdict
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.table import Table

from cli.config_options import config_options, field_default
from cli.errors import UserError, user_errors
from cli.progress import progress_bar
from magvla_data.contract import TASK_HELP
from magvla_data.record.episode import RecordConfig
from magvla_data.record.session import Session, SessionError, episode_files
from magvla_data.record.sim_recorder import FAULT_KINDS, FaultPlan, SimRecordConfig, record_sim_session
from magvla_data.record.writer import DiskFullError

if TYPE_CHECKING:
    from magvla_data.record.hw_recorder import HardwareRecordConfig


class Backend(StrEnum):
    sim = "sim"
    hardware = "hardware"


class Clock(StrEnum):
    wall = "wall"
    simulated = "simulated"


def _parse_fault(text: str) -> FaultPlan:
    """KIND@SECONDS[:ARM][/EPISODE], e.g. manipulator_lost@3.5:1 or camera_stall@2/1."""
    try:
        head, _, episode = text.partition("/")
        kind, _, rest = head.partition("@")
        at, _, arm = rest.partition(":")
        return FaultPlan(kind=kind, at_s=float(at or 2.0), arm=int(arm or 0), episode=int(episode or 0))
    except ValueError as exc:
        raise UserError(f"--inject-fault {text!r}: {exc} (format KIND@SECONDS[:ARM][/EPISODE])") from None


def _episodes_table(session: Session, title: str) -> Table:
    table = Table(title=title)
    for col in ("episode", "task", "seed", "status", "frames", "duration (s)", "transport", "reason"):
        table.add_column(col)
    for e in session.episodes:
        transport = "" if not e.summary else ("yes" if e.summary.get("transport_success") else "no")
        table.add_row(
            str(e.index), e.task, str(e.seed), e.status, str(e.frames), f"{e.duration_s:.1f}", transport, e.reason or ""
        )
    return table


# the options' names where they differ from SimRecordConfig's fields
_NAMES = {"max_duration_s": "max_duration", "force_cue_n_per_un": "force_cue", "faults": "inject_fault"}


def _parse_faults(texts: list[str] | None) -> tuple[FaultPlan, ...]:
    return tuple(_parse_fault(text) for text in texts or [])


@user_errors
@config_options(
    SimRecordConfig,
    param="request",
    names=_NAMES,
    convert={"faults": (list[str] | None, None, _parse_faults)},
    help={"task": TASK_HELP, "faults": f"Simulate a fault: KIND@SECONDS[:ARM][/EPISODE], KIND one of "
          f"{', '.join(FAULT_KINDS)}."},
    skip=("hold_s",),
)  # fmt: skip
def record(
    out: Annotated[Path, typer.Option(help="Session folder (created, or appended to).")],
    request: SimRecordConfig,
    backend: Annotated[Backend, typer.Option(help="sim: the simulated rig; hardware: the lab rig.")] = Backend.sim,
    config: Annotated[Path | None, typer.Option(help="Rig config file (YAML or TOML), for --backend hardware.")] = None,
    live: Annotated[bool, typer.Option(help="Show a live view in Rerun while recording (hardware).")] = False,
    clock: Annotated[
        Clock,
        typer.Option(
            help="--backend hardware: the loop's master clock. simulated: a rig config whose every device is "
            "`simulated` runs the same loop in simulated time, as fast as the CPU goes and the same every run "
            "(needs --episodes)."
        ),
    ] = Clock.wall,
    as_json: Annotated[bool, typer.Option("--json", help="Print the session's episodes as JSON.")] = False,
) -> None:
    """Record teleoperated episodes: haptic input, manipulator states, commands and microscope video.

    With --backend sim a scripted operator drives the simulated rig unattended (faster than real time unless
    --realtime). Every episode is one append-only MCAP file, fsynced every 0.5 s; a crash or a kill loses at
    most the last moments of the episode in flight, and the next command that opens the session recovers it.

    With --backend hardware the two Touch devices drive the two uMp manipulators (hold the clutch button to
    move an arm); keys in the terminal: s start, n next episode, r re-record, e end episode, q quit.

    Examples:
      magvla record --backend sim --task A --episodes 3 --seed 0 --out RAW
      magvla record --backend hardware --config rig.yaml --task B --out RAW
      magvla record --backend hardware --config rig-simulated.yaml --clock simulated --episodes 2 --out RAW
    """
    if backend is Backend.hardware:
        from cli.record_hardware import record_hardware

        if config is None:
            raise UserError("--backend hardware needs --config RIG.yaml (see docs/hardware.md)")
        record_hardware(config, out, _on_the_lab_rig(request), live, simulated_clock=clock is Clock.simulated)
    elif clock is not Clock.wall:
        raise UserError("--clock is for --backend hardware (--backend sim runs in simulated time unless --realtime)")
    else:
        try:
            _record_sim(out, request)
        except DiskFullError as exc:
            print(
                f"magvla: error: {exc.filename}: disk full; the session stopped, earlier episodes are intact "
                f"(free some space, then run: magvla recover {out})",
                file=sys.stderr,
            )
            raise typer.Exit(1) from None
    session = Session.open(out)
    if as_json:
        print(json.dumps([asdict(e) for e in session.episodes]))
    else:
        Console().print(_episodes_table(session, f"Session {out}"))


def _on_the_lab_rig(request: SimRecordConfig) -> HardwareRecordConfig:
    """``request``'s recording on the lab rig; an option that only the simulated rig has is refused, named."""
    from magvla_data.record.hw_recorder import HardwareRecordConfig

    shared = {f.name for f in dataclasses.fields(RecordConfig)}
    for f in dataclasses.fields(SimRecordConfig):
        if f.name not in shared and getattr(request, f.name) != field_default(f):
            flag = "--" + _NAMES.get(f.name, f.name).replace("_", "-")
            raise UserError(f"{flag} is for --backend sim: the lab rig has no simulator to give it to")
    return HardwareRecordConfig(**{name: getattr(request, name) for name in shared})


def _record_sim(out: Path, request: SimRecordConfig) -> None:
    """``request``'s episodes on the simulated rig, with a progress bar."""
    title = "[bold]recording[/] episode {task.fields[ep]}/{task.fields[n]}"
    with progress_bar(Console(stderr=True), title, "{task.completed:.0f}/{task.total:.0f} s", elapsed=True) as bar:
        job = bar.add_task("rec", total=request.max_duration_s, ep=1, n=request.episode_count)
        record_sim_session(
            out, request, on_progress=lambda k, t, total: bar.update(job, completed=t, total=total, ep=k + 1)
        )


@user_errors
def recover(
    raw: Annotated[Path, typer.Argument(help="Session folder to recover.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the recovered episodes as JSON.")] = False,
) -> None:
    """Rebuild episodes that a crash or a kill left unfinished, keeping everything that reached the disk; and a
    session.json that is lost or damaged, from the episode files themselves (each holds its metadata and end
    record), keeping the curation decisions and label files.

    Nothing is deleted: the original bytes of every file it rebuilds, or cannot read at all, stay in
    RAW/quarantine/ (the manifest's "quarantined" and "reason" say which and why; a damaged session.json is kept
    there too). A session that is being recorded is refused (its recorder holds the session's lock). Any command
    that opens a session recovers unfinished episodes first; run it by hand to see what was recovered.

    Example: magvla recover RAW
    """
    notes: list[str] = []
    try:
        if not raw.is_dir():
            raise UserError(f"{raw}: no recording session here (no such folder)")
        try:
            session = Session.open(raw, create=False, owner="magvla recover")
        except SessionError:
            if not (raw / "session.json").exists() and not episode_files(raw):
                raise
            session, notes = Session.rebuild(raw)
            notes.insert(0, f"rebuilt session.json from {len(session.episodes)} episode file(s)")
        with session:
            recovered = session.recovered
    except DiskFullError as exc:
        raise UserError(f"{exc.filename}: disk full; free some space and run magvla recover again") from None
    if as_json:
        print(json.dumps([asdict(e) for e in recovered]))
        return
    console = Console()
    for note in notes:
        print(f"{raw}: {note}")
    if not recovered:
        print(f"{raw}: nothing to recover; every episode is finished")
    else:
        print(f"{raw}: recovered {len(recovered)} episode(s)")
        for e in recovered:
            if e.quarantined:
                print(f"  episode {e.index}: original bytes kept in {raw / e.quarantined}")
    console.print(_episodes_table(session, f"Session {raw}"))
