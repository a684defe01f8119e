"""Fixtures of the fault tests, over :mod:`tests.helpers.faults`."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.helpers.faults import make_writable


@pytest.fixture
def writable_again(tmp_path: Path):
    """Makes ``tmp_path`` writable again after the test, so pytest can remove it."""
    yield
    make_writable(tmp_path)


@pytest.fixture(scope="module")
def session_copy(tmp_path_factory: pytest.TempPathFactory, shared_twin_session: dict) -> Path:
    """The shared twin session's raw, interim and processed files, in a folder of its own."""
    src = Path(shared_twin_session["root"])
    dst = tmp_path_factory.mktemp("signals")
    for sub in ("raw", "interim", "processed"):
        shutil.copytree(src / sub, dst / sub)
    return dst
