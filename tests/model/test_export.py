"""Export (export.py) on a trained run: the folder copied whole, damage named, the output complete or absent.
The merged export over a hub backbone is tested end to end in test_hub_path.py."""

import shutil
from pathlib import Path

import pytest

from magvla_model.export import ExportError, export_policy


def test_the_adapter_export_is_the_policy_folder(tiny_run: Path, tmp_path: Path) -> None:
    out = export_policy(tiny_run / "policy", tmp_path / "OUT")
    names = sorted(p.name for p in (tiny_run / "policy").iterdir())
    assert sorted(p.name for p in out.iterdir()) == names
    for name in names:
        if (out / name).is_file():
            assert (out / name).read_bytes() == (tiny_run / "policy" / name).read_bytes()
    with pytest.raises(ExportError, match="OUT: already exists"):
        export_policy(tiny_run / "policy", out)


def test_a_damaged_weights_file_is_named_and_nothing_is_written(tiny_run: Path, tmp_path: Path) -> None:
    src = tmp_path / "policy"
    shutil.copytree(tiny_run / "policy", src)
    weights = next(src.glob("*.safetensors"))
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])  # cut short
    with pytest.raises(ExportError, match=f"{weights.name}: damaged or cut short"):
        export_policy(src, tmp_path / "OUT")
    assert not (tmp_path / "OUT").exists() and not list(tmp_path.glob("*partial*"))


@pytest.mark.parametrize("name", ["adapter_model.safetensors", "backbone.safetensors"])
def test_a_policy_missing_a_weights_file_is_not_exported(name: str, tiny_run: Path, tmp_path: Path) -> None:
    src = tmp_path / "policy"
    shutil.copytree(tiny_run / "policy", src)
    (src / name).unlink()  # the copy would load as a policy without its LoRA / with a random base
    with pytest.raises(ExportError, match=f"{src / name}: missing"):
        export_policy(src, tmp_path / "OUT")
    assert not (tmp_path / "OUT").exists() and not list(tmp_path.glob("*partial*"))


def test_merging_a_tiny_backbone_is_refused_with_the_reason(tiny_run: Path, tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="--merged needs a policy with LoRA on a hub backbone"):
        export_policy(tiny_run / "policy", tmp_path / "OUT", merged=True)
    assert not (tmp_path / "OUT").exists()
    with pytest.raises(ExportError, match="directory does not exist"):
        export_policy(tiny_run / "policy", tmp_path / "no" / "OUT")
