"""The links' weight in the twin's statics: the same masses, lengths and orientation as the chain
dynamics of chapter IV, and the two physics models of one finger agree at rest."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import optimize

from rig.config import load_rig_config
from rig.dynamics import FingerDynamics
from rig.kinematics import tendon_commands_from_total
from rig.twin.finger import FingerStatics

CFG = load_rig_config("twin")
STIFFNESS = np.asarray(CFG.twin.finger.joint_stiffness_nmm_per_rad.as_tuple())


def _statics(gravity: bool = True, pretension_n: float = 1.25) -> FingerStatics:
    return FingerStatics(CFG.finger, STIFFNESS, pretension_n, 8, gravity=gravity)


def _settle(statics: FingerStatics, flexor_mm: float, extensor_mm: float) -> np.ndarray:
    th = np.zeros(3)
    for _ in range(10):
        th = statics.solve(flexor_mm, extensor_mm, th).theta_rad
    return th


def test_the_weight_on_the_straight_mcp_is_m_g_r() -> None:
    # By hand: each moving link's weight at its middle, its lever from the MCP (or DIP) joint.
    f = CFG.finger
    _, l1, l2, l3 = f.link_lengths_mm.as_tuple()
    _, m1, m2, m3 = f.link_masses_g.as_tuple()
    g = -f.gravity_m_s2[2]
    mcp = g * 1e-3 * (m1 * l1 / 2 + m2 * (l1 + l2 / 2) + m3 * (l1 + l2 + l3 / 2))
    dip = g * 1e-3 * m3 * l3 / 2
    assert mcp == pytest.approx(9.19, abs=0.01)  # the figure docs/design.md quotes
    tau = _statics().gravity_torque_nmm(np.zeros(3))
    assert tau[2] == pytest.approx(mcp, rel=1e-12) and tau[0] == pytest.approx(dip, rel=1e-12)
    # The dynamics' N(q) is the same load (N m, the opposite sign: the torque that holds it).
    n = FingerDynamics.from_config(f).gravity_torque(np.zeros(4))
    assert -1e3 * n[1] == pytest.approx(mcp, rel=1e-9)
    # Flexed to 90 deg at the MCP the proximal link hangs: its weight has no lever there.
    flexed = _statics().gravity_torque_nmm(np.radians([0.0, 0.0, 90.0]))
    assert flexed[2] < 0.5 * mcp
    assert not _statics(gravity=False).gravity_torque_nmm(np.zeros(3)).any()


def test_the_weight_sags_the_rest_pose_and_the_tendons_hold_it() -> None:
    # Palm down, the weight flexes the finger; the two pre-tensioned tendons, not the hood
    # springs alone, hold it within a few degrees at rest.
    off, on = _settle(_statics(False), 0.0, 0.0), _settle(_statics(True), 0.0, 0.0)
    sag = np.degrees(on - off)
    assert sag[2] > 0.5 and np.all(np.abs(sag) < 4.0), sag
    # With both tendons slack (no pre-tension, the extensor paid out) the springs alone hold
    # the weight: each joint gives about tau_g / k.
    slack = _settle(_statics(True, pretension_n=0.0), 0.0, 20.0)
    tau = _statics().gravity_torque_nmm(slack)
    assert np.degrees(slack[2]) == pytest.approx(np.degrees(tau[2] / STIFFNESS[2]), rel=0.02)


def test_the_springs_spread_the_motion_as_the_coupling_does_under_gravity() -> None:
    # The hood springs are fitted with the weight on (configs/rig/twin.yaml): the equilibrium
    # follows finger.coupling's spread within a few degrees over the sweep.
    st = _statics()
    err = []
    for total in (20.0, 60.0, 120.0):
        want, xf, xe = tendon_commands_from_total(total, finger=CFG.finger)
        err.append(np.degrees(_settle(st, float(xf), float(xe))) - want)
    # 4.6 deg rms at these springs; the weightless twin's springs (10 / 11.3 / 13.8 N mm/rad)
    # left 10 deg, the DIP barely moving at mid-range.
    rms = float(np.sqrt(np.mean(np.square(err))))
    assert rms < 5.5, np.round(err, 1)


def _chain_torque(statics: FingerStatics, flexor_mm: float, extensor_mm: float):
    """``q -> tau``: the finger's tendons and springs on the chain (N m, ``q`` order); the
    prototype has no abduction joint, held at 0 by a stiff spring."""

    def tau(q: np.ndarray) -> np.ndarray:
        out = np.empty(4)
        out[0] = -0.05 * q[0]
        out[1:] = 1e-3 * statics.passive_torque_nmm(q[:0:-1], flexor_mm, extensor_mm)[::-1]
        return out

    return tau


def test_statics_and_dynamics_agree_at_equilibrium() -> None:
    # Held tendon travels (a 90 deg total command, every joint off its stops). The chain
    # dynamics of chapter IV, with their own N(q), come to rest (qd = qdd = 0) where
    # M^-1 (tau(q) - N(q)) vanishes; found from the weightless posture, it is the statics'.
    st = _statics()
    _, xf, xe = tendon_commands_from_total(90.0, finger=CFG.finger)
    xf, xe = float(xf), float(xe)
    statics_deg = np.degrees(_settle(st, xf, xe))
    assert np.all(statics_deg > 5.0)
    weightless_deg = np.degrees(_settle(_statics(False), xf, xe))
    assert np.abs(weightless_deg - statics_deg).max() > 2.0  # the weight matters here
    dyn = FingerDynamics.from_config(CFG.finger)
    tau = _chain_torque(st, xf, xe)
    q0 = np.r_[0.0, np.radians(weightless_deg[::-1])]
    rest = optimize.root(lambda q: dyn.forward_dynamics(q, np.zeros(4), tau(q)), q0, tol=1e-12)
    assert rest.success
    assert np.degrees(rest.x[:0:-1]) == pytest.approx(statics_deg, abs=1e-4)
    # A stable rest: the net stiffness -d(tau - N)/dq is positive definite, so any damping
    # brings the chain there.
    h = 1e-6
    cols = [
        (tau(rest.x + e) - dyn.gravity_torque(rest.x + e))
        - (tau(rest.x - e) - dyn.gravity_torque(rest.x - e))
        for e in np.eye(4) * h
    ]
    stiffness = -np.array(cols).T / (2 * h)
    assert np.allclose(stiffness, stiffness.T, atol=1e-6)
    assert np.linalg.eigvalsh(0.5 * (stiffness + stiffness.T)).min() > 0
