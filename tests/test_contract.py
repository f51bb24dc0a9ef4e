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


def test_every_task_message_and_help_comes_from_the_contract() -> None:
    """Errors and --help about the task are derived from ``contract.Task`` (``task_error``, ``TASK_HELP``): none
    spells "A, B or C" by hand, so adding a phantom changes them all."""
    import re

    import pytest

    from magvla_data.errors import ConfigError

    assert contract.TASKS == tuple(t.value for t in contract.Task) == ("A", "B", "C")
    assert contract.task_error("B") is None and contract.task_error("D") == "must be one of A, B, C, got 'D'"
    with pytest.raises(ConfigError, match=r"^RolloutConfig.task must be one of A, B, C, got 'a'$"):
        contract.check_task("a", "RolloutConfig.task")
    spelled = re.compile(r"\bA, B,? (or|and) C\b|'A', 'B'")
    offenders = []
    for path, node in _nodes():
        scopes = [node.exc] if isinstance(node, ast.Raise) and node.exc is not None else []
        scopes += [k.value for k in getattr(node, "keywords", []) if k.arg == "help"]
        for scope in scopes:
            for leaf in ast.walk(scope):
                if isinstance(leaf, ast.Constant) and isinstance(leaf.value, str) and spelled.search(leaf.value):
                    offenders.append(f"{path.relative_to(ROOT)}:{leaf.lineno} {leaf.value!r}")
    assert offenders == [], offenders


def test_the_record_quality_is_defined_once() -> None:
    """Every ``jpeg_quality`` default is ``contract.RECORD_QUALITY``, never the number spelled out."""
    offenders = []
    for path, node in _nodes():
        pairs: list[tuple[str, ast.AST | None]] = []
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            pairs.append((node.target.id, node.value))
        if isinstance(node, ast.FunctionDef):
            args = node.args.args + node.args.kwonlyargs
            defaults = [None] * (len(node.args.args) - len(node.args.defaults)) + list(node.args.defaults)
            pairs += [(a.arg, d) for a, d in zip(args, defaults + list(node.args.kw_defaults), strict=False)]
        for name, default in pairs:
            if (
                "jpeg_quality" in name
                and isinstance(default, ast.Constant)
                and default.value == contract.RECORD_QUALITY
            ):
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} {name}")
    assert offenders == [], offenders
