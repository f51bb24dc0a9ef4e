"""The contract's names are defined once (magvla_data/contract.py) and imported everywhere else."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

from magvla_data import contract

ROOT = Path(__file__).resolve().parents[1]
NAMES = {n for n in vars(contract) if n.isupper()}


def _nodes() -> Iterator[tuple[Path, ast.AST]]:
    """Every AST node of every module outside the contract, with its file."""
    for folder in ("magvla_data", "magvla_model", "cli", "plugins"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path != ROOT / "magvla_data" / "contract.py":
                for node in ast.walk(ast.parse(path.read_text())):
                    yield path, node


def test_no_module_redefines_a_name_of_the_contract() -> None:
    assert {"ARMS", "TASKS", "CAMERA_FPS", "IMAGE_KEY", "STATE_NAMES", "ACTION_NAMES"} <= NAMES
    offenders = []
    for path, node in _nodes():
        targets = node.targets if isinstance(node, ast.Assign) else [getattr(node, "target", None)]
        if isinstance(node, ast.Assign | ast.AnnAssign):
            for t in targets:
                if isinstance(t, ast.Name) and t.id in NAMES:
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} {t.id}")
    assert offenders == [], offenders


def test_no_module_spells_out_the_tasks_or_the_arms() -> None:
    """The literal values too: a tuple or list of exactly the tasks or the arms is the contract's, imported."""
    values = {tuple(contract.TASKS), tuple(contract.ARMS)}
    offenders = []
    for path, node in _nodes():
        literal = isinstance(node, ast.Tuple | ast.List) and all(isinstance(e, ast.Constant) for e in node.elts)
        if literal and tuple(e.value for e in node.elts) in values:  # type: ignore[attr-defined]
            offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert offenders == [], offenders


def test_no_module_spells_out_a_key_or_a_file_name_of_the_contract() -> None:
    """The dataset's feature keys and the split file, as string literals: imported from the contract instead.
    (Dotted names only: ``action`` is also a plain word, e.g. a Rerun entity path.)"""
    values = {v for v in vars(contract).values() if isinstance(v, str) and "." in v}
    assert {"observation.images.microscope", "split.json"} <= values
    offenders = [
        f"{path.relative_to(ROOT)}:{node.lineno} {node.value!r}"
        for path, node in _nodes()
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in values
    ]
    assert offenders == [], offenders
