"""The hardware side of ``magvla record`` (imported only for --backend hardware)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from cli import keys as terminal
from cli.errors import UserError
from magvla_data.record.hw_recorder import HardwareRecordConfig, record_hardware_session
from magvla_data.rig.config import load_rig_config
from magvla_data.rig.hardware import HardwareRig
from magvla_data.rig.interfaces import DeviceLostError
from magvla_data.rig.sensapex_uMp import HardwareSDKMissing


def record_hardware(
    config_path: Path, out: Path, task: str, max_duration_s: float, jpeg_quality: int, operator: str, live: bool
) -> None:
    rig_config = load_rig_config(config_path)
    cfg = HardwareRecordConfig(task=task, operator=operator, max_duration_s=max_duration_s, jpeg_quality=jpeg_quality)
    try:
        rig = HardwareRig(rig_config)
    except HardwareSDKMissing as exc:
        raise UserError(str(exc)) from None
    except DeviceLostError as exc:
        raise UserError(f"{config_path}: {exc}") from None
    view = None
    if live:
        from magvla_data.record.live_view import RerunLiveView

        view = RerunLiveView()
    try:
        with terminal.TerminalKeys() as keys:
            record_hardware_session(out, rig, cfg, keys, on_status=lambda m: print(m, file=sys.stderr), live=view)
    except DeviceLostError as exc:
        print(f"magvla: error: {exc}; all motion stopped, the episode was kept (aborted)", file=sys.stderr)
        raise typer.Exit(1) from None
    finally:
        rig.close()
        if view is not None:
            view.close()
