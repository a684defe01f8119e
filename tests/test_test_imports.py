"""Tests share code only through ``tests/helpers/``; benchmarks, studies and the product never
import ``tests``.

Every import a module runs counts, lazy ones inside functions included; relative imports are
resolved against the module's package. See README.md, Development.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HELPERS = "tests.helpers"
IMPORT_LINE = re.compile(r"\s*(from\s+\S+\s+import|import)\s")


def _import_statements(source: str) -> list[ast.stmt]:
    """The import statements of ``source``, each parsed alone (much cheaper than parsing the
    whole file); a line of prose that reads like one does not parse and is left out."""
    found: list[ast.stmt] = []
    lines = source.splitlines()
    for i, line in enumerate(lines):
        if not IMPORT_LINE.match(line):
            continue
        text, j = line.strip(), i
        while (text.count("(") > text.count(")") or text.endswith("\\")) and j < i + 50:
            j += 1
            text = text.rstrip("\\") + " " + (lines[j].strip() if j < len(lines) else ")")
        try:
            found.extend(ast.parse(text).body)
        except SyntaxError:
            continue
    return found


def imported_modules(source: str, module: str) -> set[str]:
    """The modules ``source`` (the text of ``module``) imports, ``from a import b`` as ``a.b``."""
    package = module.rpartition(".")[0]
    found: set[str] = set()
    for node in _import_statements(source):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return found


def _wrong(source: str, module: str) -> list[str]:
    """What ``module`` imports from ``tests`` that it may not: outside ``tests/`` anything of
    it, inside only :mod:`tests.helpers`."""
    inside = module.split(".")[0] == "tests"
    wrong = []
    for name in sorted(imported_modules(source, module)):
        if name != "tests" and not name.startswith("tests."):
            continue
        if inside and (name == HELPERS or name.startswith(HELPERS + ".")):
            continue
        wrong.append(name)
    return wrong


def _module(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts)


def test_the_rule_sees_what_it_forbids() -> None:
    assert _wrong("from tests.pipeline.train.test_train import TINY", "tests.pipeline.x") == [
        "tests.pipeline.train.test_train.TINY"
    ]
    assert _wrong("def f():\n    from .test_signals import told\n", "tests.pipeline.faults.t")
    assert _wrong("from tests.rig.hardware.conftest import OVERRIDES_ENV", "tests.rig.x")
    lazy = (
        '"""Docs.\n\nimport the table (prose)\n"""\n\n\n'
        "def f():\n    from tests.rig import (\n        test_x,\n    )\n"
    )
    assert _wrong(lazy, "tests.rig.y") == ["tests.rig.test_x"]
    assert _wrong("from tests.helpers.settings import TINY", "tests.pipeline.x") == []
    assert _wrong("from tests.helpers.settings import TINY", "benchmarks.bench_x")
    assert _wrong("import tests.helpers.shared", "studies.daily_path")


def test_no_test_imports_another_test_module() -> None:
    paths = sorted((ROOT / "tests").rglob("*.py"))
    assert len(paths) > 100 and (ROOT / "tests" / "helpers" / "shared.py") in paths
    wrong = {}
    for path in paths:
        if bad := _wrong(path.read_text(), _module(path)):
            wrong[str(path.relative_to(ROOT))] = bad
    assert not wrong, f"import these from tests/helpers/ instead: {wrong}"


def test_benchmarks_studies_and_the_product_never_import_tests() -> None:
    wrong = {}
    for folder in ("benchmarks", "studies", "pipeline", "rig"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if bad := _wrong(path.read_text(), _module(path)):
                wrong[str(path.relative_to(ROOT))] = bad
    assert not wrong
