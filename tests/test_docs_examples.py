"""Every Python example in README.md and docs/ runs, against models the suite exports.

The rule (README.md, Development): every fenced block opened by a line ```` ```python ```` in
``README.md`` or any ``docs/**/*.md`` runs here. The blocks of one document run in order in one
namespace, with the working directory a fresh folder whose ``models/`` is a copy of the suite's
exported models (:mod:`tests.helpers.shipped_models`: every target's ``v1``, and
``v1-twin-s9-camera`` calibrated to session ``twin-s9``). A block that cannot run here (it
needs the rig, a camera, a long run) is marked by the line before its fence,
``<!-- docs-test: skip <why> -->``; it is reported as skipped with that reason
(``test_a_marked_block_is_listed``).
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OPEN = re.compile(r"^\s*```python\s*$")
SKIP = re.compile(r"^\s*<!--\s*docs-test:\s*skip\s+(?P<why>.+?)\s*-->\s*$")


@dataclass(frozen=True)
class Block:
    doc: str  # relative to the repository
    line: int  # of the opening fence, 1-based
    source: str
    skip: str | None  # why it does not run here


def documents() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def blocks(path: Path) -> list[Block]:
    """The ```python blocks of one document, with their skip marks."""
    lines = path.read_text().splitlines()
    out, i = [], 0
    while i < len(lines):
        if not OPEN.match(lines[i]):
            i += 1
            continue
        indent = len(lines[i]) - len(lines[i].lstrip())
        prev = next((ln for ln in reversed(lines[:i]) if ln.strip()), "")
        mark = SKIP.match(prev)
        j = i + 1
        while j < len(lines) and lines[j].strip() != "```":
            j += 1
        if j == len(lines):
            raise AssertionError(f"{path}:{i + 1}: a ```python block that is never closed")
        body = "\n".join(ln[indent:] for ln in lines[i + 1 : j])
        rel = str(path.relative_to(ROOT))
        out.append(Block(rel, i + 1, body + "\n", mark.group("why") if mark else None))
        i = j + 1
    return out


ALL = [b for d in documents() for b in blocks(d)]
DOCS = sorted({b.doc for b in ALL})


def test_every_python_block_is_found() -> None:
    """Each ```python opening line of every document is one block here (no fence missed)."""
    for d in documents():
        opened = sum(1 for ln in d.read_text().splitlines() if OPEN.match(ln))
        assert opened == len(blocks(d)), d
    assert any(b.doc == "README.md" for b in ALL) and any(b.doc.startswith("docs/") for b in ALL)


@pytest.fixture(scope="module")
def workdir(shipped_models: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The models folder the examples name (``models``), a copy: an example may write."""
    out = tmp_path_factory.mktemp("docs")
    shutil.copytree(shipped_models / "models", out / "models")
    return out


@pytest.mark.parametrize("doc", DOCS)
def test_a_documents_examples_run(doc: str, workdir: Path, monkeypatch, tmp_path: Path) -> None:
    here = tmp_path / "cwd"
    shutil.copytree(workdir, here)
    monkeypatch.chdir(here)
    namespace: dict[str, object] = {"__name__": "__docs__"}
    # A document whose every block is marked runs nothing here (the marks are listed below).
    for b in (b for b in ALL if b.doc == doc and b.skip is None):
        # Compiled under "<doc>:<line>": a failure's traceback names the document's line.
        code = compile("\n" * b.line + b.source, f"{b.doc}", "exec")
        exec(code, namespace)  # the documents' own examples


@pytest.mark.parametrize("block", [b for b in ALL if b.skip], ids=lambda b: f"{b.doc}:{b.line}")
def test_a_marked_block_is_listed(block: Block) -> None:
    pytest.skip(f"{block.doc}:{block.line}: {block.skip}")
