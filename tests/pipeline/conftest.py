"""Fixtures of the pipeline tests: small processed data sets made from the twin."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.pipeline.twin_dataset import write_twin_sessions


@pytest.fixture(scope="session")
def twin_processed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three twin sessions (seeds 1-3, protocol ``mixed``) in processed form, ~9 s once.

    Shared by every test of the session: copy it before changing anything.
    """
    out = tmp_path_factory.mktemp("twin-processed")
    write_twin_sessions(out, seeds=(1, 2, 3))
    return out
