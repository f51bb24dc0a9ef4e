"""magvla push through the real huggingface_hub client; only its HTTP layer is faked (an httpx MockTransport
that answers like the hub: create the repo, preupload, commit)."""

from __future__ import annotations

import base64
import json
import shutil
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml
from typer.testing import CliRunner

from cli.main import app
from magvla_data.dataset.hub import front_matter, hub_card, upload_files

runner = CliRunner()


class FakeHub:
    """What the hub's HTTP API would have received."""

    def __init__(self) -> None:
        self.created: list[dict[str, Any]] = []
        self.files: dict[str, bytes] = {}
        self.header: dict[str, Any] = {}
        self.requests: list[str] = []
        self.validated: list[Any] = []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        path = request.url.path
        self.requests.append(f"{request.method} {path}")
        assert request.url.host == "hub.test"  # nothing leaves the machine
        if path == "/api/validate-yaml":  # the client checks the card's metadata before uploading
            body = json.loads(request.content)
            meta = yaml.safe_load(body["content"].split("---\n")[1])
            self.validated.append(meta)
            ok = isinstance(meta, dict) and body["repoType"] == "dataset"
            return httpx.Response(200 if ok else 400, json={"errors": [] if ok else [{"message": "bad"}]})
        if path == "/api/repos/create":
            self.created.append(json.loads(request.content))
            return httpx.Response(200, json={"url": "https://hub.test/datasets/my-lab/phantom"})
        if path.startswith("/api/datasets/my-lab/phantom/preupload/"):
            files = json.loads(request.content)["files"]
            return httpx.Response(
                200,
                json={"files": [{"path": f["path"], "uploadMode": "regular", "shouldIgnore": False} for f in files]},
            )
        if path.startswith("/api/datasets/my-lab/phantom/commit/"):
            for line in request.content.decode().splitlines():
                item = json.loads(line)
                if item["key"] == "header":
                    self.header = item["value"]
                elif item["key"] == "file":
                    self.files[item["value"]["path"]] = base64.b64decode(item["value"]["content"])
            return httpx.Response(
                200,
                json={"commitUrl": "https://hub.test/datasets/my-lab/phantom/commit/abc", "commitOid": "a" * 40},
            )
        return httpx.Response(404, json={"error": f"unexpected {request.method} {path}"})


@pytest.fixture
def fake_hub(monkeypatch: pytest.MonkeyPatch):
    import huggingface_hub
    from huggingface_hub import constants

    hub = FakeHub()
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", False)
    monkeypatch.setattr(constants, "ENDPOINT", "https://hub.test")
    monkeypatch.setattr(
        constants, "HUGGINGFACE_CO_URL_TEMPLATE", "https://hub.test/{repo_id}/resolve/{revision}/{filename}"
    )
    monkeypatch.setenv("HF_TOKEN", "hf_fake")
    huggingface_hub.set_client_factory(lambda: httpx.Client(transport=httpx.MockTransport(hub)))
    yield hub
    huggingface_hub.set_client_factory(httpx.Client)
    huggingface_hub.close_session()


def test_push_uploads_the_dataset_in_one_commit_without_the_cache(
    sim_ds: Path, fake_hub: FakeHub, tmp_path: Path
) -> None:
    sim_ds = Path(shutil.copytree(sim_ds, tmp_path / "DS"))
    cache = sim_ds / ".magvla_cache" / "train"
    cache.mkdir(parents=True, exist_ok=True)
    (cache / "frames_32.npy").write_bytes(b"derived")  # never uploaded
    result = runner.invoke(app, ["push", str(sim_ds), "--repo-id", "my-lab/phantom", "--private", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["repo_id"] == "my-lab/phantom" and summary["commit"] == "a" * 40
    created = {"name": "phantom", "organization": "my-lab", "visibility": "private", "type": "dataset"}
    assert fake_hub.created == [created]
    expected = {p.as_posix() for p in upload_files(sim_ds)}
    assert set(fake_hub.files) == expected and not any(".magvla_cache" in f for f in fake_hub.files)
    for name in ("split.json", "train/meta/info.json", "test/data/chunk-000/file-000.parquet"):
        assert fake_hub.files[name] == (sim_ds / name).read_bytes(), name
    videos = [f for f in fake_hub.files if f.endswith(".mp4")]
    assert videos and all(fake_hub.files[v] == (sim_ds / v).read_bytes() for v in videos)
    card = fake_hub.files["README.md"].decode()
    meta = yaml.safe_load(card.split("---\n")[1])
    assert meta["license"] == "cc-by-4.0" and "LeRobot" in meta["tags"] and meta["task_categories"] == ["robotics"]
    splits = {d["split"]: d["path"] for d in meta["configs"][0]["data_files"]}
    assert splits == {
        "train": "train/data/*/*.parquet",
        "validation": "val/data/*/*.parquet",
        "test": "test/data/*/*.parquet",
    }
    assert "my-lab/phantom" in card and "| train |" in card  # the repo id, and the card's own table
    assert fake_hub.validated and fake_hub.validated[-1]["license"] == "cc-by-4.0"


def test_the_built_card_has_front_matter_that_the_hub_reads(sim_ds: Path) -> None:
    card = (sim_ds / "README.md").read_text()
    assert card.startswith(front_matter())
    meta = yaml.safe_load(card.split("---\n")[1])
    assert [d["split"] for d in meta["configs"][0]["data_files"]] == ["train", "validation", "test"]
    again = hub_card(hub_card(card, "a/b", "mit"), "a/b", "mit")  # idempotent: one front matter, one hub line
    assert again.count("---\n") == 2 and again.count("Hub: [a/b]") == 1


@pytest.mark.parametrize(
    ("repo", "message"),
    [("phantom", "expected ORG/NAME"), ("a/b/c", "expected ORG/NAME"), ("-x/y", "expected ORG/NAME")],
)
def test_bad_repo_ids_and_folders_are_one_line(sim_ds: Path, tmp_path: Path, repo: str, message: str) -> None:
    result = runner.invoke(app, ["push", str(sim_ds), "--repo-id", repo])
    assert result.exit_code == 2 and message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    result = runner.invoke(app, ["push", str(tmp_path), "--repo-id", "a/b"])
    assert result.exit_code == 2 and "not a magvla dataset (no split.json)" in result.stderr


def test_offline_mode_is_named(sim_ds: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from huggingface_hub import constants

    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    result = runner.invoke(app, ["push", str(sim_ds), "--repo-id", "a/b"])
    assert result.exit_code == 2 and "HF_HUB_OFFLINE=1 is set" in result.stderr


def test_a_hub_that_refuses_is_one_line(sim_ds: Path, fake_hub: FakeHub) -> None:
    import huggingface_hub

    huggingface_hub.set_client_factory(
        lambda: httpx.Client(transport=httpx.MockTransport(lambda r: httpx.Response(401, json={"error": "bad token"})))
    )
    huggingface_hub.close_session()
    result = runner.invoke(app, ["push", str(sim_ds), "--repo-id", "my-lab/phantom"])
    assert result.exit_code == 2 and "my-lab/phantom: the upload failed" in result.stderr, result.output
    assert len(result.stderr.strip().splitlines()) == 1


def test_a_link_out_of_the_dataset_is_never_uploaded(sim_ds: Path, fake_hub: FakeHub, tmp_path: Path) -> None:
    ds = Path(shutil.copytree(sim_ds, tmp_path / "DS"))
    secret = tmp_path / "secret.txt"
    secret.write_text("not for the hub")
    (ds / "train" / "notes.txt").symlink_to(secret)
    result = runner.invoke(app, ["push", str(ds), "--repo-id", "my-lab/phantom"])
    assert result.exit_code == 2 and "notes.txt" in result.stderr and "outside" in result.stderr
    assert fake_hub.files == {} and fake_hub.created == []


def test_a_dataset_being_rebuilt_is_not_pushed(sim_ds: Path, fake_hub: FakeHub) -> None:
    from magvla_data.atomic import OutputLock

    with OutputLock(sim_ds, "magvla build-dataset"):
        result = runner.invoke(app, ["push", str(sim_ds), "--repo-id", "my-lab/phantom"])
    assert result.exit_code == 2 and "being written by magvla build-dataset" in result.stderr
    assert fake_hub.files == {}
