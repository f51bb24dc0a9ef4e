"""The tests mirror the packages: every module of the two libraries is imported by name by some test, and every
subpackage has its test folder (tests/<name>/ for magvla_data, tests/model/<name>/ for magvla_model)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIBRARIES = {"magvla_data": ROOT / "tests", "magvla_model": ROOT / "tests" / "model"}


def _modules() -> list[tuple[str, Path]]:
    out = []
    for lib in LIBRARIES:
        for path in sorted((ROOT / lib).rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            if path.name == "__init__.py" and not re.search(r"^(def|class) ", path.read_text(), re.M):
                continue  # a package marker or re-exports: its modules are tested one by one
            parts = path.relative_to(ROOT).with_suffix("").parts
            out.append((".".join(parts[:-1] if path.name == "__init__.py" else parts), path))
    return out


def test_every_module_is_imported_by_a_test() -> None:
    tests = [p.read_text() for p in (ROOT / "tests").rglob("*.py")]
    untested = []
    for module, _ in _modules():
        parent, _, leaf = module.rpartition(".")
        name, home = re.escape(module), re.escape(parent)
        pattern = re.compile(rf"from {name} import|import {name}\b|from {home} import [^\n]*\b{leaf}\b")
        if not any(pattern.search(text) for text in tests):
            untested.append(module)
    assert untested == [], f"modules without a direct test: {untested}"


def test_every_subpackage_has_its_test_folder() -> None:
    missing = []
    for lib, tests in LIBRARIES.items():
        for package in sorted(p.parent for p in (ROOT / lib).glob("*/__init__.py")):
            if not (tests / package.name).is_dir():
                missing.append(f"{lib}/{package.name} -> {(tests / package.name).relative_to(ROOT)}")
    assert missing == [], f"subpackages without a test folder: {missing}"


def _imports(path: Path) -> set[str]:
    import ast

    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_imports_run_one_way() -> None:
    """cli/ may import both libraries but only main.py the Typer app; magvla_data never imports magvla_model."""
    cycles = [
        str(p.relative_to(ROOT))
        for p in (ROOT / "cli").glob("*.py")
        if p.name != "main.py" and "cli.main" in _imports(p)
    ]
    upward = [
        str(p.relative_to(ROOT))
        for p in (ROOT / "magvla_data").rglob("*.py")
        if any(name.split(".")[0] in ("magvla_model", "cli") for name in _imports(p))
    ]
    assert cycles == [] and upward == [], (cycles, upward)


def test_every_command_is_run_by_a_test() -> None:
    """The cli/ modules are tested through their commands: each one's name is an argument some test passes."""
    import typer

    from cli.main import app

    commands = sorted(typer.main.get_command(app).commands)  # type: ignore[attr-defined]
    tests = "\n".join(p.read_text() for p in (ROOT / "tests").rglob("*.py") if p.name != "test_layout.py")
    untested = [c for c in commands if not re.search(rf"[\"']{re.escape(c)}[\"']", tests)]
    assert len(commands) >= 16 and untested == [], untested


def test_no_two_floors_of_a_library_import_each_other() -> None:
    """A library's floors (its subpackages, and its top-level modules each as one) import one another one way only:
    a loop means a shared type sits a floor too high (teleop was rig's, curation record's)."""
    import ast
    import itertools

    for lib in LIBRARIES:
        imports: dict[str, set[str]] = {}
        for path in (ROOT / lib).rglob("*.py"):
            floor = path.relative_to(ROOT / lib).parts[0].removesuffix(".py")
            for node in ast.walk(ast.parse(path.read_text())):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    names = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
                for name in names:
                    parts = name.split(".")
                    if parts[0] == lib and len(parts) > 1 and parts[1] != floor:
                        imports.setdefault(floor, set()).add(parts[1])
        floors = {f for f in imports} | {f for fs in imports.values() for f in fs}
        loops = [
            (a, b)
            for a, b in itertools.combinations(sorted(floors), 2)
            if b in imports.get(a, set()) and a in imports.get(b, set())
        ]
        assert set(loops) == KNOWN_LOOPS.get(lib, set()), f"{lib}: floors that import each other: {loops}"


# the loops left, to shrink (the test fails when one goes, so that it comes off this list): rig/simulated.py, the
# simulator as rig parts, sits in rig but needs sim (the simulated devices) and record's takeover trigger, and
# rig/hardware.py opens it; the two belong a floor above rig, sim and record
KNOWN_LOOPS = {"magvla_data": {("record", "rig"), ("rig", "sim")}}


def test_every_realtime_test_is_in_a_file_the_makefiles_realtime_run_collects(request) -> None:  # noqa: ANN001
    """`make unit` collects the realtime run from the files that spell the realtime marker (the Makefile's
    REALTIME_FILES): a realtime test elsewhere (marked through a helper or a parametrization) would never run."""
    makefile = (ROOT / "Makefile").read_text()
    mark = "mark" + ".realtime"  # spelled apart: this file holds no realtime test, and the grep should not list it
    assert (
        "REALTIME_FILES = $(shell grep -rl --include='test_*.py' '" + mark.replace(".", "\\.") + "' tests)" in makefile
    )
    from tests.conftest import REALTIME_PATHS

    marked = request.config.stash[REALTIME_PATHS]
    if not marked:
        pytest.skip("no realtime test collected in this run (run with the whole suite)")
    assert all(mark in path.read_text() for path in marked), marked
