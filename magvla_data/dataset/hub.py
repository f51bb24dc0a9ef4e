"""Hub-ready datasets: the card's YAML front matter, and ``magvla push`` through huggingface_hub's own API.

One hub dataset repository holds the whole dataset folder: ``train/``, ``val/`` and ``test/`` (each a LeRobot v3
dataset), ``split.json`` and the card (``README.md``), whose front matter gives the license, tags, task category
and one ``configs`` entry with a data-file pattern per split, so the hub's viewer shows the three splits.
The frame cache (``.magvla_cache``) and leftovers of interrupted builds are never uploaded.
"""

from __future__ import annotations

import errno
import re
from pathlib import Path
from typing import Any

from magvla_data.atomic import OutputLock
from magvla_data.contract import SPLIT_FILE
from magvla_data.dataset.split import SPLITS
from magvla_data.errors import BadInput
from magvla_data.paths import OutsideFolderError, inside

TAGS = ("LeRobot", "magvla", "robotics", "microrobot", "magnetic-manipulation")
HUB_SPLIT_NAMES = {"train": "train", "val": "validation", "test": "test"}
NEVER_UPLOADED = (".magvla_cache", ".partial-", ".old-", ".tmp", ".lock")
_REPO_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,95}/[A-Za-z0-9][A-Za-z0-9._-]{0,95}$")


class HubError(BadInput):
    """A dataset or repository id that cannot be pushed; the message names it and the cause."""


def front_matter(license: str = "cc-by-4.0", repo_id: str | None = None) -> str:
    """The card's YAML front matter (the hub reads license, tags, task_categories and configs)."""
    lines = ["---", f"license: {license}", "tags:", *[f"- {t}" for t in TAGS], "task_categories:", "- robotics"]
    if repo_id:
        lines.append(f"pretty_name: {repo_id.split('/', 1)[1]}")
    lines += ["configs:", "- config_name: default", "  data_files:"]
    for split in SPLITS:
        lines += [f"  - split: {HUB_SPLIT_NAMES[split]}", f"    path: {split}/data/*/*.parquet"]
    return "\n".join([*lines, "---", ""])


def strip_front_matter(card: str) -> str:
    if card.startswith("---\n"):
        end = card.find("\n---\n", 4)
        if end >= 0:
            return card[end + 5 :]
    return card


def hub_card(card: str, repo_id: str, license: str) -> str:
    """The dataset's card with front matter for ``repo_id`` and where each split lives in the repository."""
    body = strip_front_matter(card).lstrip("\n")
    where = (
        f"Hub: [{repo_id}](https://huggingface.co/datasets/{repo_id}). `train/`, `val/` and `test/` are LeRobot "
        f"v3 datasets: `hf download {repo_id} --repo-type dataset --local-dir DS`, then "
        f"`LeRobotDataset('{repo_id}', root='DS/train')` or `magvla train DS ...`."
    )
    lines = [ln for ln in body.splitlines() if not ln.startswith("Hub: [")]
    head = lines[:1] if lines and lines[0].startswith("# ") else []
    if len(lines) > len(head) and not lines[len(head)].strip():
        lines.pop(len(head))  # the blank line after the title: one comes with the hub line
    return front_matter(license, repo_id) + "\n".join([*head, "", where, *lines[len(head) :]]) + "\n"


def upload_files(ds_root: Path) -> list[Path]:
    """The files of a dataset folder that go to the hub (relative paths), in sorted order; a link that leads
    outside the folder is refused (its target's bytes would be uploaded)."""
    out = []
    for p in sorted(Path(ds_root).rglob("*")):
        rel = p.relative_to(ds_root)
        if p.is_file() and not any(mark in part for part in rel.parts for mark in NEVER_UPLOADED):
            try:
                inside(Path(ds_root), rel.as_posix(), f"{ds_root}: {rel}")
            except OutsideFolderError as exc:
                raise HubError(str(exc)) from None
            out.append(rel)
    return out


def check_dataset(ds_root: Path) -> None:
    ds_root = Path(ds_root)
    if not (ds_root / SPLIT_FILE).is_file():
        raise HubError(f"{ds_root}: not a magvla dataset (no split.json); build one with magvla build-dataset")
    for split in SPLITS:
        if not (ds_root / split / "meta" / "info.json").is_file():
            raise HubError(f"{ds_root / split}: not a LeRobot dataset (no meta/info.json)")


def push(
    ds_root: Path,
    repo_id: str,
    private: bool = False,
    license: str = "cc-by-4.0",
    token: str | None = None,
    message: str | None = None,
) -> dict[str, Any]:
    """Create (or reuse) the dataset repository ``repo_id`` and upload the dataset in one commit; returns a summary."""
    ds_root = Path(ds_root)
    if not _REPO_ID.match(repo_id):
        raise HubError(f"--repo-id {repo_id!r}: expected ORG/NAME (letters, digits, '.', '_', '-')")
    check_dataset(ds_root)
    lock = OutputLock(ds_root, "magvla push")  # no build --overwrite replaces the folder while it is uploaded
    try:
        lock.__enter__()
    except OSError as exc:  # read-only media: nobody can write the folder there either
        if exc.errno not in (errno.EROFS, errno.EACCES, errno.EPERM):
            raise
    try:
        return _push_locked(ds_root, repo_id, private, license, token, message)
    finally:
        lock.__exit__(None, None, None)


def _push_locked(
    ds_root: Path, repo_id: str, private: bool, license: str, token: str | None, message: str | None
) -> dict[str, Any]:
    from huggingface_hub import CommitOperationAdd, HfApi, constants

    if constants.HF_HUB_OFFLINE:
        raise HubError("HF_HUB_OFFLINE=1 is set; unset it to push (pushing needs the network)")
    files = upload_files(ds_root)
    card = (ds_root / "README.md").read_text() if (ds_root / "README.md").is_file() else "# magvla dataset\n"
    operations = [
        CommitOperationAdd(path_in_repo=rel.as_posix(), path_or_fileobj=str(ds_root / rel))
        for rel in files
        if rel.as_posix() != "README.md"
    ]
    operations.append(CommitOperationAdd("README.md", hub_card(card, repo_id, license).encode()))
    import httpx
    from huggingface_hub.errors import HfHubHTTPError

    api = HfApi(token=token)
    try:
        url = api.create_repo(repo_id, repo_type="dataset", private=private, exist_ok=True)
        info = api.create_commit(
            repo_id,
            operations,
            commit_message=message or f"magvla dataset ({len(operations)} files)",
            repo_type="dataset",
        )
    except (httpx.HTTPError, HfHubHTTPError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise HubError(f"{repo_id}: the upload failed ({first}); nothing was committed") from None
    return {
        "repo_id": repo_id,
        "url": str(url),
        "private": private,
        "files": len(operations),
        "bytes": sum((ds_root / rel).stat().st_size for rel in files),
        "commit": getattr(info, "oid", None),
        "commit_url": getattr(info, "commit_url", None),
    }
