"""Fixtures for driver tests: the hardware rig config, whose ports each test points at a pty."""

from __future__ import annotations

import pytest

from rig.config import RigConfig, load_rig_config


@pytest.fixture
def hw_cfg() -> RigConfig:
    """``configs/rig/hardware.yaml`` as loaded on the rig (tests replace the ports)."""
    cfg = load_rig_config("hardware")
    assert cfg.hardware is not None
    return cfg
