"""Module docstrings are summaries: at most ten lines, the detail in docs/."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rig", "pipeline", "studies", "benchmarks", "tests")
MAX_LINES = 10


def docstring_lines(source: str) -> int:
    """Lines of a module's docstring as written (0 without one)."""
    doc = ast.get_docstring(ast.parse(source), clean=False)
    return len(doc.strip().splitlines()) if doc else 0


def test_every_module_docstring_is_a_summary() -> None:
    modules = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")]
    assert len(modules) > 100  # the walk sees the project
    long = {
        str(p.relative_to(ROOT)): n
        for p in modules
        if (n := docstring_lines(p.read_text(encoding="utf-8"))) > MAX_LINES
    }
    assert not long, f"module docstrings over {MAX_LINES} lines (move the detail to docs/): {long}"


def test_the_count_sees_a_long_docstring() -> None:
    essay = '"""One line.\n\n' + "more\n" * MAX_LINES + '"""\nx = 1\n'
    assert docstring_lines(essay) > MAX_LINES
    assert docstring_lines('"""One line."""\n') == 1
    assert docstring_lines("x = 1\n") == 0
