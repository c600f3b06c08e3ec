"""The habits of the codebase, checked: lint and format clean, no import cycles, layers that only look down,
and test modules that share helpers through tests/_*.py rather than through each other or sys.path."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from _imports import PACKAGE, cycles, import_graph

ROOT = PACKAGE.parent
TESTS = ROOT / "tests"


def _ruff() -> list[str]:
    exe = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    if exe is None:  # the `test` extra installs it; without it this check cannot run and must say so
        pytest.fail("ruff is not installed: pip install -e '.[test]'")
    return [exe]


def test_ruff_lint_is_clean():
    r = subprocess.run([*_ruff(), "check", "woundview", "tests", "scripts"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


def test_ruff_format_is_clean():
    r = subprocess.run(
        [*_ruff(), "format", "--check", "woundview", "tests", "scripts"], cwd=ROOT, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


def test_the_import_graph_reader_sees_function_level_imports(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from .sub import b\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text("import pkg.a\n")
    (pkg / "c.py").write_text("from . import a\n")
    g = import_graph(pkg)
    assert g["pkg.a"] == {"pkg.sub.b"} and g["pkg.sub.b"] == {"pkg.a"} and g["pkg.c"] == {"pkg.a"}
    assert cycles(g) == [["pkg.a", "pkg.sub.b"]]


def test_the_package_has_no_import_cycle():
    assert cycles(import_graph()) == []


#: a module longer than this says at its top why it is one piece
MODULE_LINES = 600


def test_long_modules_say_why_they_are_one_piece():
    long = []
    for p in sorted(PACKAGE.rglob("*.py")):
        n = len(p.read_text().splitlines())
        doc = ast.get_docstring(ast.parse(p.read_text())) or ""
        if n > MODULE_LINES and f"Longer than the ~{MODULE_LINES} lines" not in doc:
            long.append(f"{p.relative_to(ROOT)}: {n} lines")
    assert not long, long


def test_pylint_finds_no_duplicated_code():
    pytest.importorskip("pylint", reason="pylint is in the test extra: pip install -e '.[test]'")
    r = subprocess.run(
        [sys.executable, "-m", "pylint", "--disable=all", "--enable=duplicate-code", "--score=n", "woundview"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0 and "R0801" not in r.stdout, r.stdout[-4000:] + r.stderr[-2000:]


def _imports_of(prefix: str, graph: dict[str, set[str]]) -> dict[str, set[str]]:
    return {m: deps for m, deps in graph.items() if m == prefix or m.startswith(prefix + ".")}


def test_layers_only_look_down():
    g = import_graph()
    # (lower layer, what it must never import): frame sources do not know the phantom that writes captures;
    # stages and the library do not know the records store, the exports, the app or the command line
    rules = [
        ("woundview.sources", ("woundview.phantom",)),
        ("woundview.records", ("woundview.export", "woundview.ui", "woundview.cli")),
        ("woundview.export", ("woundview.ui", "woundview.cli")),
        ("woundview.io", ("woundview.types",)),
    ]
    for stage in ("registration", "fusion", "meshing", "segmentation", "transfer", "keyframes", "types", "io"):
        rules.append((f"woundview.{stage}", ("woundview.records", "woundview.ui", "woundview.cli", "woundview.export")))
    bad = []
    for lower, banned in rules:
        for mod, deps in _imports_of(lower, g).items():
            bad += [f"{mod} imports {d}" for d in sorted(deps) if d.startswith(banned)]
    assert not bad, bad


def test_only_the_ui_imports_viser():
    bad = []
    for p in PACKAGE.rglob("*.py"):
        if "ui" in p.relative_to(PACKAGE).parts:
            continue
        for node in ast.walk(ast.parse(p.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            bad += [f"{p.relative_to(ROOT)} imports {n}" for n in names if n.split(".")[0] == "viser"]
    assert not bad, bad


def _is_sys_path_change(node: ast.AST) -> bool:
    """``sys.path.insert(...)`` / ``sys.path.append(...)`` / ``sys.path.extend(...)``."""
    f = node.func if isinstance(node, ast.Call) else None
    return (
        isinstance(f, ast.Attribute)
        and f.attr in ("insert", "append", "extend")
        and isinstance(f.value, ast.Attribute)
        and f.value.attr == "path"
        and isinstance(f.value.value, ast.Name)
        and f.value.value.id == "sys"
    )


def test_tests_share_helpers_through_helper_modules_only():
    bad = []
    for p in sorted(TESTS.glob("*.py")):
        for node in ast.walk(ast.parse(p.read_text())):
            if _is_sys_path_change(node):
                bad.append(f"{p.name}:{node.lineno}: changes sys.path (pyproject's pythonpath puts tests/ on it)")
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom):
                mods = [node.module or ""]
            bad += [f"{p.name} imports the test module {m}" for m in mods if m.split(".")[0].startswith("test_")]
    assert not bad, bad
