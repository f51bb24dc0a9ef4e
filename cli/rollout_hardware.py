"""The hardware side of ``magvla rollout`` (imported only for --backend hardware)."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from cli.errors import UserError
from magvla_data.errors import BadInput


def rollout_hardware(
    load_policies: Callable[[], list[Any]],
    config_path: Path | None,
    task: str,
    max_duration_s: float,
    ensemble: bool,
    jpeg_quality: int | None,
    corrections: Path | None = None,
    lead_in_s: float = 1.0,
    operator: str = "unknown",
    policy_name: str = "",
    decay: float = 0.01,
    state_envelope_ticks: float | None = None,
) -> None:
    from cli import keys as terminal
    from magvla_data.prompts import assign_prompt
    from magvla_data.rig.config import load_rig_config
    from magvla_data.rig.hardware import HardwareRig
    from magvla_data.rig.interfaces import DeviceLostError
    from magvla_data.rig.sensapex_uMp import HardwareSDKMissing

    if config_path is None:
        raise UserError("--backend hardware needs --config RIG.yaml (see docs/hardware.md)")
    rig = load_rig_config(config_path)
    session = _corrections_session(corrections) if corrections is not None else None
    hardware: Any = None
    try:
        # the arms and the camera as `record` opens them; the Touch devices too when an operator may take over
        hardware = HardwareRig(rig, haptics=session is not None)
        arms, camera = list(hardware.manipulators), hardware.camera
    except HardwareSDKMissing as exc:
        if session is not None:
            session.close()
        raise UserError(str(exc)) from None
    except DeviceLostError as exc:
        if session is not None:
            session.close()
        raise UserError(f"{config_path}: {exc}") from None
    try:  # the policy (and torch) once the devices answered: a missing one is named in a second, not after a load
        policies = load_policies()  # one, or several (a seed ensemble)
        policy = policies[0]  # its train split's statistics bound the state envelope
        from magvla_model.hw_rollout import control_loop
        from magvla_model.runtime import PolicyController, SafetyLimits, state_envelope

        limits = SafetyLimits.of_mappings(rig.mapping)
        if state_envelope_ticks is not None:
            try:
                limits = limits.within(*state_envelope(policy.stats, state_envelope_ticks, policy_name))
            except BadInput as exc:
                raise UserError(str(exc)) from None
    except BaseException:
        hardware.close()
        if session is not None:
            session.close()
        raise
    prompt = assign_prompt(task, "hardware", 0, split="test").text
    controller = PolicyController(policies, prompt, decay, ensemble=ensemble, jpeg_quality=jpeg_quality)
    handover = None
    if session is not None and hardware is not None:
        handover = _handover(session, hardware, rig, task, operator, policy_name, lead_in_s, jpeg_quality).start()
    print("hold SPACE to let the policy move the arms; release to stop; q or ESC: emergency stop", file=sys.stderr)
    if handover is not None:
        print("press a Touch clutch to take that arm over (recorded in the corrections session)", file=sys.stderr)
    try:
        with terminal.TerminalKeys() as keys:
            result = control_loop(
                arms,
                camera,
                controller,
                limits,
                keys,
                max_duration_s,
                um_per_tick=rig.um_per_tick,
                handover=handover,
            )
        if handover is not None:  # an open intervention episode ends with the run, aborted if a device was lost
            lost = result.ended_by == "device_lost"
            handover.close(*(("aborted", result.reason) if lost else ("complete", None)))
    finally:
        if handover is not None:  # after an unexpected error: stop the camera thread, keep what was recorded
            with contextlib.suppress(Exception):
                handover.close("aborted", "rollout stopped unexpectedly")
        hardware.close()
        if session is not None:
            session.close()
    print(
        f"ended by {result.ended_by} after {result.steps} steps ({result.commanded_steps} commanded)", file=sys.stderr
    )
    if handover is not None:
        print(f"{len(handover.episodes)} intervention episode(s) recorded in {corrections}", file=sys.stderr)
    if result.ended_by == "device_lost":
        print(f"magvla: error: {result.reason}; all motion stopped", file=sys.stderr)
        raise typer.Exit(1)


def _corrections_session(path: Path) -> Any:
    from magvla_data.record.session import Session, SessionBusyError, SessionError

    try:
        session = Session.open(path, backend="hardware", owner="magvla rollout --corrections")
    except (SessionError, SessionBusyError) as exc:
        raise UserError(str(exc)) from None
    if session.backend != "hardware":
        session.close()
        raise UserError(f"{path}: a {session.backend} session; corrections on the rig go into a hardware session")
    return session


def _handover(
    session: Any,
    hardware: Any,
    rig: Any,
    task: str,
    operator: str,
    policy_name: str,
    lead_in_s: float,
    jpeg_quality: int | None,
) -> Any:
    from magvla_data.record.episode import EpisodeOrigin
    from magvla_model.hw_corrections import ClutchHandover

    return ClutchHandover(
        session,
        hardware.manipulators,
        hardware.haptics.devices,
        rig.mapping,
        hardware.camera,
        EpisodeOrigin.hardware(rig, task, operator),
        policy_name,
        lead_in_s=lead_in_s,
        jpeg_quality=jpeg_quality or 85,
    )
