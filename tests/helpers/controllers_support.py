"""Shared by the controller tests: the repository's controller configs, read as the runner does."""

from __future__ import annotations

from typing import Any

import yaml

from rig.config import CONFIG_DIR


def controller_params(name: str, **overrides: Any) -> dict[str, Any]:
    """``params:`` of ``configs/controller/<name>.yaml`` with some keys replaced."""
    data = yaml.safe_load((CONFIG_DIR / "controller" / f"{name}.yaml").read_text())
    assert data["name"] == name
    return {**data["params"], **overrides}
