"""Fixtures for driver tests: the hardware rig config, whose ports each test points at a pty."""

from __future__ import annotations

import dataclasses
import os
import shlex

import pytest

from rig.config import RigConfig, load_rig_config

#: The emulated Dynamixel peers answer from a Python thread of the test's own process: on a
#: loaded machine later than a USB adapter's 16 ms, so their bus is given a slower adapter.
PTY_MOTOR_LATENCY_MS = 50.0


@pytest.fixture
def hw_cfg() -> RigConfig:
    """``configs/rig/hardware.yaml`` as loaded on the rig (tests replace the ports), its motor
    bus latency that of the emulated peers (``PTY_MOTOR_LATENCY_MS``)."""
    cfg = load_rig_config("hardware")
    assert cfg.hardware is not None
    hw = dataclasses.replace(cfg.hardware, motor_latency_ms=PTY_MOTOR_LATENCY_MS)
    return dataclasses.replace(cfg, hardware=hw)


#: Hydra overrides of the rig the smoke tests use (``make hardware-check ARGS="..."`` sets it).
OVERRIDES_ENV = "FIBERCAL_RIG_OVERRIDES"


def rig_as_captured(overrides: str | None = None) -> RigConfig:
    """``rig=hardware`` composed with the overrides a capture would take (default: from
    ``FIBERCAL_RIG_OVERRIDES``): the ports, camera and settings a capture of the rig uses."""
    from pipeline.config import compose, validate_config

    text = os.environ.get(OVERRIDES_ENV, "") if overrides is None else overrides
    return validate_config(compose(["rig=hardware", *shlex.split(text)])).rig


@pytest.fixture
def real_cfg() -> RigConfig:
    """The attached rig's config, as capture composes it (the smoke tests' settings)."""
    return rig_as_captured()
