"""The hardware side of ``magvla rollout`` (imported only for --backend hardware).

Every device, the corrections session and the handover close themselves on every path (``with``): a lost device,
Ctrl-C and a bug alike leave the arms stopped, the forces zeroed, an open intervention episode finished (aborted,
naming why) and the session unlocked.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from cli.errors import UserError
from magvla_data.contract import RECORD_QUALITY
from magvla_data.record.corrections import CorrectionConfig
from magvla_model.rollout_config import RolloutConfig


def rollout_hardware(
    load_policies: Callable[[], list[Any]],
    config_path: Path | None,
    rollout: RolloutConfig,
    takeovers: CorrectionConfig,
    policy_name: str = "",
) -> None:
    """One episode of ``rollout`` on the rig of ``config_path`` (task, duration, execution, JPEG quality, state
    envelope; its trials and seeds are the simulator's), a Touch clutch handing an arm over to ``takeovers.operator``
    when ``takeovers.out`` names a corrections session (the lead-in is ``takeovers.lead_in_s``; the simulated
    takeovers' triggers do not apply)."""
    from cli import keys as terminal
    from magvla_data.prompts import assign_prompt
    from magvla_data.record.clutch import ClutchHandover
    from magvla_data.record.episode import EpisodeOrigin
    from magvla_data.rig.hardware import open_rig
    from magvla_data.rig.limits import SafetyLimits

    if config_path is None:
        raise UserError("--backend hardware needs --config RIG.yaml (see docs/hardware.md)")
    corrections = takeovers.out
    with contextlib.ExitStack() as stack:
        session = stack.enter_context(_corrections_session(corrections)) if corrections is not None else None
        # the arms and the camera as `record` opens them; the Touch devices too when an operator may take over
        rig = stack.enter_context(open_rig(config_path, haptics=session is not None, operator_role="takeover"))
        # the policy (and torch) once the devices answered: a missing one is named in a second, not after a load
        policies = load_policies()  # one, or several (a seed ensemble)
        from magvla_model.hw_rollout import control_loop
        from magvla_model.runtime import PolicyController, state_envelope

        limits = SafetyLimits.of_mappings(rig.config.mapping)
        if rollout.state_envelope_ticks is not None:  # the first policy's train split bounds the state envelope
            limits = limits.within(*state_envelope(policies[0].stats, rollout.state_envelope_ticks, policy_name))
        prompt = assign_prompt(rollout.task, "hardware", 0, split="test").text
        controller = PolicyController(policies, prompt, jpeg_quality=rollout.jpeg_quality)
        handover = None
        if session is not None:
            handover = ClutchHandover(
                session,
                rig.manipulators,
                rig.haptics.devices,
                rig.config.mapping,
                rig.camera,
                EpisodeOrigin.hardware(rig.config, rollout.task, takeovers.operator),
                policy_name,
                lead_in_s=takeovers.lead_in_s,
                jpeg_quality=rollout.jpeg_quality or RECORD_QUALITY,
            )
            stack.enter_context(handover)
        print("hold SPACE to let the policy move the arms; release to stop; q or ESC: emergency stop", file=sys.stderr)
        if handover is not None:
            print("press a Touch clutch to take that arm over (recorded in the corrections session)", file=sys.stderr)
        with terminal.TerminalKeys() as keys:
            result = control_loop(
                rig.manipulators,
                rig.camera,
                controller,
                limits,
                keys,
                rollout.max_duration_s,
                control_hz=rollout.control_hz,
                um_per_tick=rig.config.um_per_tick,
                execution=rollout.execution,
                decay=rollout.decay,
                handover=handover,
            )
        if handover is not None and result.ended_by == "device_lost":  # the open episode ends aborted
            handover.close("aborted", result.reason)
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
