"""Typed parameters of the digital twin (``configs/rig/sim.yaml``, key ``rig.sim``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SimConfig:
    """Twin parameters; each effect can be switched off for tests."""
