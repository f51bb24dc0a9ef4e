"""``magvla export``: a trained policy as standard artifacts (PEFT adapter, or a merged transformers model)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from cli.errors import UserError, user_errors


@user_errors
def export(
    run: Annotated[Path, typer.Argument(help="Run folder (or saved policy folder).")],
    out: Annotated[Path, typer.Option(help="Folder to write (must not exist).")],
    merged: Annotated[
        bool, typer.Option(help="Merge the LoRA adapter into the base model and save it with save_pretrained.")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print what was written as JSON.")] = False,
) -> None:
    """Export a trained policy. By default OUT is the policy folder with its LoRA adapter in PEFT's own format
    (adapter_config.json + adapter_model.safetensors: PeftModel.from_pretrained(base, OUT) loads it over the base
    model that base.json names). With --merged, OUT/backbone is the base model with the adapter merged in
    (merge_and_unload, save_pretrained, with its processor), and OUT itself a policy that reloads to the same
    outputs without LoRA.

    Examples:
      magvla export RUN --out RUN_ADAPTER
      magvla export RUN --out RUN_MERGED --merged
    """
    from magvla_model.evaluate import policy_dir
    from magvla_model.export import export_policy

    try:
        folder = policy_dir(run)
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    written = export_policy(folder, out, merged=merged)
    files = sorted(str(p.relative_to(written)) for p in written.rglob("*") if p.is_file())
    if as_json:
        print(json.dumps({"out": str(written), "merged": merged, "files": files}))
    else:
        print(f"{written}: {'merged model + policy' if merged else 'policy with a PEFT adapter'} ({len(files)} files)")
