"""The hardware side of ``magvla rollout`` (imported only for --backend hardware)."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Any

import typer

from cli.errors import UserError


def rollout_hardware(
    policy: Any, config_path: Path | None, task: str, max_duration_s: float, ensemble: bool, jpeg_quality: int | None
) -> None:
    from magvla_data.prompts import assign_prompt
    from magvla_data.record.hw_recorder import TerminalKeys
    from magvla_data.rig.config import load_rig_config
    from magvla_data.rig.interfaces import DeviceLostError
    from magvla_data.rig.sensapex_uMp import HardwareSDKMissing
    from magvla_model.hw_rollout import control_loop, open_rig
    from magvla_model.runtime import PolicyController, SafetyLimits

    if config_path is None:
        raise UserError("--backend hardware needs --config RIG.yaml (see docs/hardware.md)")
    rig = load_rig_config(config_path)
    try:
        arms, camera = open_rig(rig)
    except HardwareSDKMissing as exc:
        raise UserError(str(exc)) from None
    except DeviceLostError as exc:
        raise UserError(f"{config_path}: {exc}") from None
    limits = SafetyLimits.of_mappings(rig.mapping)
    prompt = assign_prompt(task, "hardware", 0, split="test").text
    controller = PolicyController(policy, prompt, ensemble=ensemble, jpeg_quality=jpeg_quality)
    print("hold SPACE to let the policy move the arms; release to stop; q or ESC: emergency stop", file=sys.stderr)
    try:
        with TerminalKeys() as keys:
            result = control_loop(arms, camera, controller, limits, keys, max_duration_s, um_per_tick=rig.um_per_tick)
    finally:
        for device in (camera, *arms):
            with contextlib.suppress(Exception):
                device.close()
    print(
        f"ended by {result.ended_by} after {result.steps} steps ({result.commanded_steps} commanded)", file=sys.stderr
    )
    if result.ended_by == "device_lost":
        print(f"magvla: error: {result.reason}; all motion stopped", file=sys.stderr)
        raise typer.Exit(1)
