"""Shared test set-up: hardware tests run only where the rig is attached; twin data sets."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from tests.helpers import cpu_times
from tests.helpers.shared import built_once, shared_dir

if TYPE_CHECKING:
    from rig.config import TactileConfig

#: --doctest-modules would import the stand-in as ``pyk4a`` while collecting, and every later
#: test of that worker would then find it in sys.modules; its tests import it themselves.
collect_ignore = ["helpers/pyk4a_standin"]


def pytest_configure(config: pytest.Config) -> None:
    cpu_times.register(config)  # FIBERCAL_TEST_CPU=<file>: CPU seconds per test


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # Files with slow (scenario) tests first, each file's own order kept: `make test` hands
    # whole files to the xdist workers in this order (--no-loadscope-reorder), so the long files
    # start early and the short ones fill in at the end, instead of one long file running alone.
    slow_files = {i.nodeid.split("::")[0] for i in items if i.get_closest_marker("slow")}
    items.sort(key=lambda i: i.nodeid.split("::")[0] not in slow_files)
    if os.environ.get("FIBERCAL_HARDWARE") == "1":
        return
    skip = pytest.mark.skip(reason="needs the real rig (set FIBERCAL_HARDWARE=1 with it attached)")
    for item in items:
        # The marker, not item.keywords: keywords also hold directory names (tests/rig/hardware).
        if item.get_closest_marker("hardware") is not None:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def twin_processed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three twin sessions (seeds 1-3, protocol ``mixed``) in processed form, built once per run.

    Shared by every test of the run (pipeline and rig, every xdist worker): copy it before
    changing anything.
    """
    from pipeline.dataset.twin import write_twin_sessions

    def build(out: Path) -> None:
        write_twin_sessions(out, seeds=(1, 2, 3))

    return built_once(shared_dir(tmp_path_factory, "twin-processed"), build)


@pytest.fixture(scope="session")
def shipped_models(twin_processed: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shipped model's shape, small, with calibrated versions
    (:mod:`tests.helpers.shipped_models`), built once per run: ``<folder>/models``. Read it, or
    copy it before changing anything."""
    from tests.helpers.shipped_models import build

    return built_once(
        shared_dir(tmp_path_factory, "shipped-models"), lambda out: build(out, twin_processed)
    )


@pytest.fixture(scope="module")
def tac() -> TactileConfig:
    """The default rig's tactile pad settings (the grasp and tactile tests)."""
    from rig.config import default_rig

    c = default_rig().tactile
    assert c is not None
    return c
