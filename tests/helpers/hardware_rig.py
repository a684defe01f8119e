"""The hardware rig's settings as the driver tests and the smoke tests use them."""

from __future__ import annotations

import os
import shlex

from rig.config import RigConfig

#: The emulated Dynamixel peers answer from a Python thread of the test's own process: on a
#: loaded machine later than a USB adapter's 16 ms, so their bus is given a slower adapter.
PTY_MOTOR_LATENCY_MS = 50.0

#: Hydra overrides of the rig the smoke tests use (``make hardware-check ARGS="..."`` sets it).
OVERRIDES_ENV = "FIBERCAL_RIG_OVERRIDES"


def rig_as_captured(overrides: str | None = None) -> RigConfig:
    """``rig=hardware`` composed with the overrides a capture would take (default: from
    ``FIBERCAL_RIG_OVERRIDES``): the ports, camera and settings a capture of the rig uses."""
    from pipeline.config import compose, validate_config

    text = os.environ.get(OVERRIDES_ENV, "") if overrides is None else overrides
    return validate_config(compose(["rig=hardware", *shlex.split(text)])).rig
