"""``magvla push``: upload a built dataset to the Hugging Face hub (huggingface_hub's own API)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from cli.errors import user_errors
from magvla_data.dataset.hub import push as push_dataset


@user_errors
def push(
    ds: Annotated[Path, typer.Argument(help="Dataset folder from magvla build-dataset.")],
    repo_id: Annotated[str, typer.Option(help="Hub dataset repository, ORG/NAME (created if missing).")],
    private: Annotated[bool, typer.Option(help="Create the repository private.")] = False,
    license: Annotated[str, typer.Option(help="License in the card's front matter.")] = "cc-by-4.0",
    message: Annotated[str | None, typer.Option(help="Commit message.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the upload's summary as JSON.")] = False,
) -> None:
    """Upload DS (train/, val/, test/ LeRobot datasets, split.json, the card) to one hub dataset repository in
    one commit. The card gets the repo id and front matter (license, tags, task category, one config per split);
    the frame cache is never uploaded. Log in first (hf auth login, or HF_TOKEN).

    Example: magvla push DS --repo-id my-lab/magvla-phantom --private
    """
    summary = push_dataset(ds, repo_id, private=private, license=license, message=message)
    if as_json:
        print(json.dumps(summary))
        return
    print(f"{summary['url']}: {summary['files']} files, {summary['bytes'] / 1e6:.1f} MB (commit {summary['commit']})")
