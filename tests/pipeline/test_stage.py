"""Every command shows the same face: a package with ``run(cfg)``, ``format_summary(summary)``
(and ``needs_run(cfg)`` where it applies) behind a thin Hydra ``__main__``; the top level of
``pipeline/`` holds shared libraries only."""

from __future__ import annotations

import ast
import importlib
import inspect
import re
from pathlib import Path

import pytest

from pipeline.config import CONFIG_DIR
from pipeline.stage import STAGES, Stage, stage

ROOT = Path(__file__).resolve().parents[2]
PIPELINE = ROOT / "pipeline"
#: The most modules the top level of pipeline/ holds (shared libraries, no command).
MAX_TOP_LEVEL = 10


def make_commands() -> set[str]:
    """Every ``python -m pipeline.<x>`` the Makefile runs."""
    return set(re.findall(r"-m (pipeline(?:\.\w+)+)", (ROOT / "Makefile").read_text()))


def command_packages() -> set[str]:
    """Every package under pipeline/ with a ``__main__.py``."""
    return {".".join(p.parent.relative_to(ROOT).parts) for p in PIPELINE.rglob("__main__.py")}


def _name(node: ast.AST) -> str:
    return ast.unparse(node.func if isinstance(node, ast.Call) else node)


def main_problems(source: str, main_path: Path, package: str) -> list[str]:
    """What keeps ``__main__`` source from the stage shape: a ``main`` under
    ``@hydra.main(config_path=<configs/>, version_base="1.3")`` and ``@user_errors`` that calls
    the package's ``run`` and ``format_summary`` and formats nothing itself, run by
    ``run_cli(main)``."""
    tree = ast.parse(source)
    problems = []
    imported = {
        a.name
        for node in tree.body
        if isinstance(node, ast.ImportFrom) and node.module == package
        for a in node.names
    }
    if not {"run", "format_summary"} <= imported:
        problems.append(f"imports run and format_summary from {package}")
    if any(
        isinstance(n, ast.Import | ast.ImportFrom)
        and any(a.name == "argparse" for a in n.names) | (getattr(n, "module", "") == "argparse")
        for n in ast.walk(tree)
    ):
        problems.append("parses its own arguments (argparse)")
    mains = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "main"]
    if len(mains) != 1:
        return [*problems, "defines one main"]
    main = mains[0]
    decorators = {_name(d): d for d in main.decorator_list}
    hydra_main = decorators.get("hydra.main")
    if not isinstance(hydra_main, ast.Call):
        problems.append("main runs under @hydra.main")
    else:
        kw = {k.arg: k.value for k in hydra_main.keywords}
        if not (
            isinstance(kw.get("version_base"), ast.Constant) and kw["version_base"].value == "1.3"
        ):
            problems.append('@hydra.main(version_base="1.3")')
        path = kw.get("config_path")
        if not (
            isinstance(path, ast.Constant)
            and (main_path.parent / str(path.value)).resolve() == CONFIG_DIR.resolve()
        ):
            problems.append("@hydra.main(config_path=) names configs/")
    if "user_errors" not in decorators:
        problems.append("main is wrapped by @user_errors")
    calls = {_name(n) for n in ast.walk(main) if isinstance(n, ast.Call)}
    if not {"run", "format_summary"} <= calls:
        problems.append("main prints format_summary(run(cfg))")
    formats = [
        n
        for n in ast.walk(main)
        if isinstance(n, ast.JoinedStr)
        or (isinstance(n, ast.Call) and _name(n).endswith(".format"))
        or (isinstance(n, ast.BinOp) and isinstance(n.op, ast.Mod))
    ]
    if formats:
        problems.append("main formats text itself (that is format_summary's)")
    if len(main.body) > 4:
        problems.append(f"main is thin ({len(main.body)} statements)")
    guard = [n for n in tree.body if isinstance(n, ast.If) and "__main__" in ast.unparse(n.test)]
    if not guard or ast.unparse(guard[0].body[0]).strip() != "run_cli(main)":
        problems.append('if __name__ == "__main__": run_cli(main)')
    return problems


@pytest.mark.parametrize("name", STAGES)
def test_the_stage_face(name: str) -> None:
    module = stage(name)
    assert isinstance(module, Stage)
    for fn in ("run", "needs_run", "format_summary"):
        params = list(inspect.signature(getattr(module, fn)).parameters.values())
        required = [p for p in params if p.default is inspect.Parameter.empty]
        assert len(required) == 1, f"pipeline.{name}.{fn} must take one required argument"


@pytest.mark.parametrize("name", sorted(make_commands() | command_packages()))
def test_every_command_has_the_stage_shape(name: str) -> None:
    folder = ROOT.joinpath(*name.split("."))
    assert (folder / "__init__.py").is_file(), f"{name}: a command is a package"
    main_path = folder / "__main__.py"
    assert main_path.is_file(), f"{name}: a command has a __main__.py"
    assert main_problems(main_path.read_text(), main_path, name) == []
    module = importlib.import_module(name)
    for fn in ("run", "needs_run", "format_summary"):
        if fn == "needs_run" and not hasattr(module, fn):
            continue  # a command that always works (a report, a listing) has none
        params = list(inspect.signature(getattr(module, fn)).parameters.values())
        required = [p for p in params if p.default is inspect.Parameter.empty]
        assert len(required) == 1, f"{name}.{fn} must take one required argument"


def test_a_main_off_the_shape_is_named() -> None:
    good = (PIPELINE / "align" / "__main__.py").read_text()
    path = PIPELINE / "align" / "__main__.py"
    assert main_problems(good, path, "pipeline.align") == []
    bad = {
        'version_base="1.3"': "version_base=None",
        "print(format_summary(run(cfg)))": 'print(f"align: {run(cfg)}")',
        "@user_errors\n": "",
        "run_cli(main)": "main()",
        "import hydra\n": "import argparse\nimport hydra\n",
    }
    for old, new in bad.items():
        assert main_problems(good.replace(old, new), path, "pipeline.align"), new
    found = main_problems(good.replace('"../../configs"', '"../configs"'), path, "pipeline.align")
    assert found == ["@hydra.main(config_path=) names configs/"]


def test_the_top_level_holds_shared_libraries_only() -> None:
    modules = sorted(p for p in PIPELINE.glob("*.py") if p.name != "__init__.py")
    assert len(modules) <= MAX_TOP_LEVEL, [p.stem for p in modules]
    for path in modules:
        text = path.read_text()
        command = re.search(r"^(@hydra\.main|if __name__ == .__main__.:)", text, re.MULTILINE)
        assert command is None, f"{path.name} is a command"


def test_an_unknown_stage_is_named() -> None:
    with pytest.raises(ValueError, match="stage 'fit': not one of capture"):
        stage("fit")
