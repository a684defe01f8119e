"""Fixtures of the pipeline tests: ``twin_processed`` lives in ``tests/conftest.py``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tests.helpers.deployed import deployed
from tests.helpers.shared import built_once, shared_dir
from tests.helpers.twin_session import twin_session


@pytest.fixture(scope="session")
def shared_twin_session(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The short twin session of :mod:`tests.helpers.twin_session`, built once per test run:
    read it, or copy it before changing anything."""
    return twin_session(shared_dir(tmp_path_factory, "twin-session"))


@pytest.fixture(scope="session")
def shared_deployed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Small exported models and a fresh session (:mod:`tests.helpers.deployed`), built once
    per test run: read them, or copy ``models/`` before writing into it."""
    return deployed(shared_dir(tmp_path_factory, "deployed"))


@pytest.fixture(scope="session")
def short_sweep_models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small total-angle model of :func:`tests.helpers.controller_models.short_sweep_models`,
    built once per test run: the models folder. Read it, or copy it before writing into it."""
    from tests.helpers.controller_models import short_sweep_models

    folder = built_once(shared_dir(tmp_path_factory, "short-sweep-models"), short_sweep_models)
    return folder / "models"
