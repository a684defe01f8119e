"""The face every stage shows, so the chain and the commands treat them alike.

A stage is a package (or a module) under ``pipeline/`` with three functions:

* ``run(cfg) -> summary``: do the work the config asks for and return what was done, as a
  JSON-able dict (the same dict the stage writes beside its outputs where it writes one);
* ``needs_run(cfg) -> bool``: whether its outputs are missing or older than its inputs, decided
  by the stage itself (the chain never looks at another stage's files);
* ``format_summary(summary) -> str``: the summary as a few lines for the terminal.

``python -m pipeline.<stage>`` runs ``print(format_summary(run(cfg)))`` under Hydra.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol, runtime_checkable

#: The stages, in the order ``make all`` runs the first six.
STAGES = ("capture", "extract", "align", "train", "evaluate", "export", "calibrate")


@runtime_checkable
class Stage(Protocol):
    """What :data:`STAGES` modules provide (checked by ``tests/pipeline/test_stage.py``)."""

    def run(self, cfg: Any) -> dict[str, Any]: ...

    def needs_run(self, cfg: Any) -> bool: ...

    def format_summary(self, summary: dict[str, Any]) -> str: ...


def stage(name: str) -> Stage:
    """The stage module ``pipeline.<name>``; a :class:`ValueError` names an unknown stage."""
    if name not in STAGES:
        raise ValueError(f"stage {name!r}: not one of {', '.join(STAGES)}")
    module = importlib.import_module(f"pipeline.{name}")
    assert isinstance(module, Stage), f"pipeline.{name} lacks run, needs_run or format_summary"
    return module
