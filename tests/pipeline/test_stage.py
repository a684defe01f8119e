"""Every stage shows the same face: ``run(cfg)``, ``needs_run(cfg)``, ``format_summary(summary)``,
and a ``python -m`` entry point."""

from __future__ import annotations

import importlib.util
import inspect

import pytest

from pipeline.stage import STAGES, Stage, stage


@pytest.mark.parametrize("name", STAGES)
def test_the_stage_face(name: str) -> None:
    module = stage(name)
    assert isinstance(module, Stage)
    for fn in ("run", "needs_run", "format_summary"):
        params = list(inspect.signature(getattr(module, fn)).parameters.values())
        required = [p for p in params if p.default is inspect.Parameter.empty]
        assert len(required) == 1, f"pipeline.{name}.{fn} must take one required argument"
    main = (
        f"pipeline.{name}.__main__"
        if importlib.util.find_spec(f"pipeline.{name}").submodule_search_locations
        else f"pipeline.{name}"
    )
    assert importlib.util.find_spec(main) is not None


def test_an_unknown_stage_is_named() -> None:
    with pytest.raises(ValueError, match="stage 'fit': not one of capture"):
        stage("fit")
