"""Fixtures for driver tests: the hardware rig config, whose ports each test points at a pty."""

from __future__ import annotations

import dataclasses

import pytest

from rig.config import RigConfig, load_rig_config
from tests.helpers.hardware_rig import PTY_MOTOR_LATENCY_MS, rig_as_captured


@pytest.fixture
def hw_cfg() -> RigConfig:
    """``configs/rig/hardware.yaml`` as loaded on the rig (tests replace the ports), its motor
    bus latency that of the emulated peers (``PTY_MOTOR_LATENCY_MS``)."""
    cfg = load_rig_config("hardware")
    assert cfg.hardware is not None
    hw = dataclasses.replace(cfg.hardware, motor_latency_ms=PTY_MOTOR_LATENCY_MS)
    return dataclasses.replace(cfg, hardware=hw)


@pytest.fixture
def real_cfg() -> RigConfig:
    """The attached rig's config, as capture composes it (the smoke tests' settings)."""
    return rig_as_captured()
