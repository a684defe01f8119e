"""Limits of the finger chain for its controllers: joint torques, reference ranges, travel.

Numbers come from the rig config (``configs/rig/common.yaml``); joint order is the chain's,
``(abduction, mcp, pip, dip)`` (:data:`rig.controllers.dynamics.JOINT_NAMES`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rig.config import ConfigError, JointRangesDeg, RigConfig
from rig.controllers.safety import CommandLimits

FloatArray = NDArray[np.float64]


def torque_limits(rig_cfg: RigConfig) -> list[CommandLimits]:
    """Per-joint torque limits in N m, in ``q`` order (abduction, MCP, PIP, DIP).

    The tendon force stays under ``motor.max_tendon_force_n`` (5 N, seed ch. VI 2); through the
    extensor arc radius ``r`` of Table 6 (the moment arm of either tendon, which agree within a
    few per cent at the straight pose) that bounds each flexion torque to ``+-F_max r``. The
    abduction joint has no tendon on the prototype: ``finger.abduction_moment_arm_mm`` (assumed).
    """
    finger = rig_cfg.finger
    if finger.abduction_moment_arm_mm is None:
        raise ConfigError("rig.finger.abduction_moment_arm_mm: missing, the torque limits need it")
    f_max = rig_cfg.motor.max_tendon_force_n
    r = finger.tendon.r_mm
    arms_mm = (finger.abduction_moment_arm_mm, r.mcp, r.pip, r.dip)
    return [CommandLimits(-f_max * a * 1e-3, f_max * a * 1e-3) for a in arms_mm]


def joint_limits_rad(rig_cfg: RigConfig) -> FloatArray:
    """Joint ranges ``(4, 2)`` in rad, ``q`` order: abduction, then the operating ranges."""
    return _q_ranges_rad(rig_cfg, rig_cfg.finger.operating_deg)


def travel_limits_rad(rig_cfg: RigConfig) -> FloatArray:
    """Where a joint must never be ``(4, 2)`` in rad: abduction range, then the hard stops."""
    return _q_ranges_rad(rig_cfg, rig_cfg.finger.hard_stops_deg)


def _q_ranges_rad(rig_cfg: RigConfig, flexion_deg: JointRangesDeg) -> FloatArray:
    """The abduction range, then ``flexion_deg``'s MCP, PIP and DIP ranges, in ``q`` order."""
    finger = rig_cfg.finger
    if finger.abduction_deg is None:
        raise ConfigError("rig.finger.abduction_deg: missing, the finger dynamics need it")
    q = [finger.abduction_deg, flexion_deg.mcp, flexion_deg.pip, flexion_deg.dip]
    return np.radians(np.array(q, dtype=np.float64))
