"""The hardware side of ``magvla record`` (imported only for --backend hardware)."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

import typer

from cli import keys as terminal
from magvla_data.pacing import SimulatedClock
from magvla_data.record.hw_recorder import HardwareRecordConfig, record_hardware_session
from magvla_data.rig.hardware import open_rig
from magvla_data.rig.interfaces import DeviceLostError


def record_hardware(
    config_path: Path, out: Path, cfg: HardwareRecordConfig, live: bool, simulated_clock: bool = False
) -> None:
    with contextlib.ExitStack() as stack:
        clock = SimulatedClock() if simulated_clock else None
        rig = stack.enter_context(open_rig(config_path, clock=clock))  # closed on every path: arms stopped, forces 0
        view = None
        if live:
            from magvla_data.record.live_view import RerunLiveView

            view = stack.enter_context(contextlib.closing(RerunLiveView()))
        try:
            with terminal.TerminalKeys() as keys:
                record_hardware_session(out, rig, cfg, keys, on_status=lambda m: print(m, file=sys.stderr), live=view)
        except DeviceLostError as exc:
            print(f"magvla: error: {exc}; all motion stopped, the episode was kept (aborted)", file=sys.stderr)
            raise typer.Exit(1) from None
