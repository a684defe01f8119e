"""Shared test set-up: hardware tests run only where the rig is attached."""

from __future__ import annotations

import os

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if os.environ.get("FIBERCAL_HARDWARE") == "1":
        return
    skip = pytest.mark.skip(reason="needs the real rig (set FIBERCAL_HARDWARE=1 with it attached)")
    for item in items:
        # The marker, not item.keywords: keywords also hold directory names (tests/rig/hardware).
        if item.get_closest_marker("hardware") is not None:
            item.add_marker(skip)
