"""docs/reliability.md's fault matrix: every cell's test exists and runs in ``make test``.

Read from the sources (``ast``), not by running pytest: a named test must be a module-level
function of its file, neither it nor its module marked ``hardware`` (skipped off the rig),
``skip`` or ``xfail``, with no ``skipif`` whose condition holds here and no ``pytest.skip`` in
its body; and ``make test`` must deselect nothing (no ``-m``, ``-k`` or ``--deselect`` in its
recipe or in pytest's ``addopts``).
"""

from __future__ import annotations

import ast
import os
import re
import shutil
import sys
import tomllib
from pathlib import Path

from pipeline.stage import STAGES

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "reliability.md"
#: What a ``skipif`` condition may use, evaluated here as pytest would.
_NAMESPACE = {"sys": sys, "os": os, "Path": Path, "shutil": shutil}


def _matrix_rows() -> list[list[str]]:
    text = DOC.read_text().split("## Fault matrix", 1)[1]
    rows = []
    for line in text.splitlines():
        if line.startswith("|") and not line.startswith(("| stage", "|---")):
            rows.append([c.strip() for c in line.strip().strip("|").split(" | ")])
    return rows


def _named_tests() -> list[tuple[str, str | None]]:
    """``(file, test)`` for every test the matrix names (``test`` None: the whole file)."""
    out: list[tuple[str, str | None]] = []
    for row in _matrix_rows():
        current = None
        for ref in re.findall(r"`([^`]+)`", row[-1]):
            if ref.startswith("tests/"):
                current, _, name = ref.partition("::")
                out.append((current, name or None))
            elif ref.startswith("::") and current is not None:
                out.append((current, ref[2:]))
    return out


def _marks(decorators: list[ast.expr]) -> list[ast.expr]:
    """The ``pytest.mark.<x>`` decorators or ``pytestmark`` entries."""
    return [d for d in decorators if "pytest.mark." in ast.unparse(d)]


def _holds_back(mark: ast.expr) -> str | None:
    """Why ``mark`` keeps its test out of ``make test`` here, or None."""
    text = ast.unparse(mark)
    for kind in ("hardware", "xfail"):
        if f"pytest.mark.{kind}" in text:
            return text
    if re.search(r"pytest\.mark\.skip\b(?!if)", text):
        return text
    if not (isinstance(mark, ast.Call) and "pytest.mark.skipif" in text and mark.args):
        return None
    try:  # the condition, evaluated as pytest would (our own sources, so eval is safe)
        holds = eval(ast.unparse(mark.args[0]), dict(_NAMESPACE))
    except Exception as exc:  # a name of its module: say so rather than guess
        return f"{text} (cannot tell whether it holds here: {exc})"
    return f"{text} (true here)" if holds else None


def _module_marks(tree: ast.Module) -> list[ast.expr]:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "pytestmark" for t in node.targets
        ):
            value = node.value
            return list(value.elts) if isinstance(value, ast.List | ast.Tuple) else [value]
    return []


def test_every_named_test_exists_and_runs_in_make_test() -> None:
    named = _named_tests()
    assert len(named) > 50  # the parse found the matrix
    problems = []
    trees: dict[str, ast.Module] = {}
    for file, name in named:
        path = ROOT / file
        if not path.is_file():
            problems.append(f"{file}: no such file")
            continue
        tree = trees.setdefault(file, ast.parse(path.read_text()))
        marks = _module_marks(tree)
        if name is not None:
            funcs = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
            if name not in funcs:
                problems.append(f"{file}::{name}: no such test")
                continue
            marks += _marks(funcs[name].decorator_list)
            body = ast.unparse(funcs[name])
            if "pytest.skip(" in body or "importorskip(" in body:
                problems.append(f"{file}::{name}: may skip itself")
        problems += [f"{file}::{name}: {why}" for m in marks if (why := _holds_back(m))]
    assert not problems, "\n".join(problems)


def test_every_stage_has_fault_cells() -> None:
    stages = {s.strip("` ") for row in _matrix_rows() for s in row[0].split(",")}
    missing = [s for s in STAGES if not any(s in cell for cell in stages)]
    assert not missing, f"stages with no fault cell in {DOC.name}: {missing}"


def test_make_test_deselects_nothing() -> None:
    makefile = (ROOT / "Makefile").read_text()
    recipe = makefile.split("\ntest:", 1)[1].split("\n\n", 1)[0].split(" -m pytest", 1)[1]
    addopts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"][
        "addopts"
    ]
    for where, text in (("make test", recipe), ("addopts", addopts)):
        assert not re.search(r"(^|\s)(-m|-k|--deselect|--ignore)(\s|=|$)", text), (where, text)
