"""``magvla episodes``: see every episode of a session, reject / accept / trim it (recordings never change)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table
from typer.core import TyperGroup

from cli.errors import UserError, user_errors
from cli.progress import progress_bar
from magvla_data.episodes import COLUMNS, episode_rows
from magvla_data.labels.override import move_switch
from magvla_data.record.curation import decide
from magvla_data.record.session import Session


class _ListByDefault(TyperGroup):
    """``magvla episodes RAW`` is ``magvla episodes list RAW``."""

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ("-h", "--help"):
            args = ["list", *args]
        return super().parse_args(ctx, args)


app = typer.Typer(
    cls=_ListByDefault,
    no_args_is_help=True,
    help=(
        "Curation: one row per episode (magvla episodes RAW), and decisions stored beside the recordings in "
        "RAW/curation.json with when they were made: reject, accept, trim. Recorded files never change; "
        "label-phases and build-dataset honour the decisions."
    ),
)


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else ""
    if isinstance(v, float):
        return f"{v:.2f}"
    if isinstance(v, list):
        return "-".join(f"{x:g}" for x in v)
    return str(v)


@app.command("list")
@user_errors
def list_episodes(
    raw: Annotated[list[Path], typer.Argument(help="Session folders.")],
    quick: Annotated[
        bool, typer.Option(help="Skip the integrity check and content hash (read only the manifest and side files).")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help='Print {"episodes": [...]} as JSON.')] = False,
) -> None:
    """One row per episode: task, operator, seed, status (complete, aborted, recovered, timeout, damaged,
    rejected), frames, duration, dropped frames, camera stalls, label confidence and switch time, trim, reject
    reason, intervention flag and duplicate-of (same recorded content as an earlier episode).

    Every finished episode is read in full (integrity check and content hash) unless --quick.

    Examples:
      magvla episodes RAW
      magvla episodes RAW RAW2 --json
    """
    console = Console(stderr=True)
    with progress_bar(console) as progress:
        bar = progress.add_task("checking episodes", total=None)
        rows = episode_rows(raw, quick=quick, on_episode=lambda: progress.advance(bar))
    if as_json:
        print(json.dumps({"episodes": rows}))
        return
    table = Table(title=", ".join(map(str, raw)))
    headers = {
        "index": "#",
        "duration_s": "s",
        "frames": "frames",
        "intervention": "interv.",
        "dropped_frames": "dropped",
        "camera_stalls": "cam stalls",
        "stalls": "stalls",
        "label_confidence": "conf",
        "switch_time_s": "switch s",
        "reject_reason": "reject reason",
        "duplicate_of": "duplicate of",
    }
    multi = len(raw) > 1
    if multi:
        table.add_column("session")
    columns = COLUMNS
    for c in columns:
        table.add_column(headers.get(c, c))
    for r in rows:
        cells = [_fmt(r[c]) for c in columns]
        if r["status"] == "damaged":
            cells[columns.index("reject_reason")] = "; ".join(r["problems"])
        table.add_row(*([Path(r["session"]).name] if multi else []), *cells)
    out = Console()
    if not out.is_terminal:  # a pipe or a file: do not squeeze the table into 80 columns
        out = Console(width=200)
    out.print(table)
    stale = [r["key"] for r in rows if str(r["labels"]).startswith("stale")]
    if stale:
        print("labels older than the trim (run magvla label-phases): " + ", ".join(stale))


def _session(raw: Path) -> tuple[Session, dict[int, float | None]]:
    session = Session.open(raw, create=False)
    durations = {e.index: (None if e.status == "recording" else e.duration_s) for e in session.episodes}
    return session, durations


def _report(raw: Path, index: int, state: Any, as_json: bool) -> None:
    if as_json:
        print(json.dumps({"session": str(raw), "episode": index} | state.to_json()))
        return
    what = f"rejected ({state.reason})" if state.rejected else "kept"
    trim = f", trimmed to {state.trim[0]:g}-{state.trim[1]:g} s" if state.trim else ""
    print(f"{raw}: episode {index} {what}{trim} (decided {state.decided_at})")


_EPISODE = Annotated[int, typer.Option("--episode", help="Episode index in the session.")]
_JSON = Annotated[bool, typer.Option("--json", help="Print the episode's new state as JSON.")]


@app.command("reject")
@user_errors
def reject(
    raw: Annotated[Path, typer.Argument(help="Session folder.")],
    episode: _EPISODE,
    reason: Annotated[str, typer.Option(help="Why (listed in the dataset card).")],
    as_json: _JSON = False,
) -> None:
    """Leave an episode out of labels and datasets (its file stays as recorded; accept undoes it).

    Example: magvla episodes reject RAW --episode 3 --reason "robot stuck on the wall"
    """
    _, durations = _session(raw)
    _, state = decide(raw, episode, "reject", episodes=durations, reason=reason)
    _report(raw, episode, state, as_json)


@app.command("accept")
@user_errors
def accept(
    raw: Annotated[Path, typer.Argument(help="Session folder.")], episode: _EPISODE, as_json: _JSON = False
) -> None:
    """Undo a rejection (the rejection stays in the log with its date).

    Example: magvla episodes accept RAW --episode 3
    """
    _, durations = _session(raw)
    _, state = decide(raw, episode, "accept", episodes=durations)
    _report(raw, episode, state, as_json)


@app.command("trim")
@user_errors
def trim(
    raw: Annotated[Path, typer.Argument(help="Session folder.")],
    episode: _EPISODE,
    start: Annotated[float, typer.Option(help="Kept span's start, s from the episode start.")] = 0.0,
    end: Annotated[
        float | None, typer.Option(help="Kept span's end, s from the episode start (default: its end).")
    ] = None,
    as_json: _JSON = False,
) -> None:
    """Keep only START..END seconds of an episode in labels and datasets (a trim of the whole episode clears it).

    Run label-phases again afterwards: labels cover the kept span, and build-dataset refuses stale ones.

    Example: magvla episodes trim RAW --episode 2 --start 1.5 --end 18
    """
    _, durations = _session(raw)
    _, state = decide(raw, episode, "trim", episodes=durations, start_s=start, end_s=end)
    _report(raw, episode, state, as_json)


@app.command("switch")
@user_errors
def switch(
    raw: Annotated[Path, typer.Argument(help="Session folder.")],
    episode: _EPISODE,
    at: Annotated[
        float | None, typer.Option(help="The switch, s from the episode start (the first frame at or after it).")
    ] = None,
    auto: Annotated[bool, typer.Option("--auto", help="Remove the override: the automatic switch again.")] = False,
    as_json: _JSON = False,
) -> None:
    """Move an episode's approach -> transport switch by hand, and label it again.

    Writes episode_NNNNNN.labels.override.json (the recording is never touched) and relabels the episode, as
    magvla review does when its switch is dragged; --auto removes the override.

    Example: magvla episodes switch RAW --episode 2 --at 7.4
    """
    if (at is None) == (not auto):
        raise UserError("give --at SECONDS or --auto")
    labels = move_switch(raw, episode, None if auto else at)
    if as_json:
        print(
            json.dumps(
                {
                    "session": str(raw),
                    "episode": episode,
                    "switch_time_s": labels.switch_time_s,
                    "source": labels.source,
                }
            )
        )
        return
    where = (
        "no switch (approach throughout)" if labels.switch_time_s is None else f"switch at {labels.switch_time_s:.2f} s"
    )
    print(f"{raw}: episode {episode}: {where} ({labels.source})")
