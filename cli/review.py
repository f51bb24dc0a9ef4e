"""``magvla review``: curation in the browser, served on 127.0.0.1 with a secret token in the URL."""

from __future__ import annotations

import json
import sys
import webbrowser
from pathlib import Path
from typing import Annotated

import typer

from cli.config_options import config_options
from cli.errors import user_errors
from magvla_data.review.server import ReviewServer, ReviewServerConfig
from magvla_data.review.state import ReviewState


@user_errors
@config_options(ReviewServerConfig)
def review(
    raw: Annotated[list[Path], typer.Argument(help="Session folders (simulated or hardware, finished or live).")],
    config: ReviewServerConfig,
    open_browser: Annotated[bool, typer.Option("--open", help="Open the page in this machine's browser.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help='Print {"url": ...} as JSON once it listens.')] = False,
) -> None:
    """Review sessions in a browser: every episode with the columns and flags of magvla episodes (flagged first,
    filterable), and one at a time its microscope video with both arms' paths, the phase timeline (labels and
    their confidence, the override, the simulator's phases, the kept span, stalls and dropped frames) and the
    speed profile, all seeking together. Decisions from the keyboard or the buttons (accept, reject with a
    reason, trim in/out at the current time, the phase switch moved by dragging) are written to curation.json
    and the label override files by the same code as magvla episodes; decisions made there show on the page
    without a reload. A session being recorded can be reviewed: the episode in flight is read-only.

    The page answers on 127.0.0.1 only, to the URL printed here (it holds a random token). Ctrl-C stops it.

    Examples:
      magvla review RAW
      magvla review RAW RAW2 --port 8765
    """
    server = ReviewServer(ReviewState(raw), config)
    try:  # Ctrl-C at any moment from here stops it cleanly
        server.start()
        if as_json:
            print(json.dumps({"url": server.url, "sessions": [str(r) for r in raw]}), flush=True)
        else:
            print(f"magvla review: {len(raw)} session(s) at {server.url}", flush=True)
            print("  (Ctrl-C stops it)", file=sys.stderr, flush=True)
        if open_browser:
            webbrowser.open(server.url)
        server.wait()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
