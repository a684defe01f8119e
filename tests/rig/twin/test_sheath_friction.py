"""The sheath's capstan friction: the band it holds the tendon in, and no flexion on release."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rig.config import load_rig_config
from rig.fibre import FibreTendon
from rig.kinematics import tendon_excursions
from rig.twin.clocks import TwinClock
from rig.twin.finger import FingerState, SheathFriction
from rig.twin.world import World


def _state(flexor_stretch_mm: float, flexor_joint_n: float, fibre: FibreTendon) -> FingerState:
    return FingerState(
        theta_rad=np.zeros(3), flexor_n=fibre.tension_n(flexor_stretch_mm), extensor_n=0.0,
        flexor_joint_n=flexor_joint_n, extensor_joint_n=0.0,
        flexor_stretch_mm=flexor_stretch_mm, extensor_stretch_mm=0.0,
    )  # fmt: skip


def test_the_ratio_stays_in_the_capstan_band_and_sticks_inside_it() -> None:
    cfg = load_rig_config("twin")
    fibre = FibreTendon(cfg.finger.fibre)
    friction = SheathFriction(cfg.twin.friction, 1.0, 1.0, fibre)
    lo, hi = math.exp(-1.0), math.exp(1.0)
    stretch = 2.0
    motor_n = fibre.tension_n(stretch)
    # Loading: the joint side at the lower end of the band, the motor pulling further.
    g, _ = friction.update(0.1, 0.0, _state(stretch, lo * motor_n, fibre))
    assert g == pytest.approx(lo)
    # A small release: inside the band, the joint side keeps its tension.
    joint_n = lo * motor_n
    g, _ = friction.update(-0.2, 0.0, _state(stretch, joint_n, fibre))
    assert lo < g < hi
    assert g * fibre.tension_n(stretch - 0.2) == pytest.approx(joint_n)
    # Released far: the motor side has left the band, the joint side slides with it.
    g, _ = friction.update(-1.9, 0.0, _state(stretch, joint_n, fibre))
    assert g == pytest.approx(hi)
    assert g * fibre.tension_n(stretch - 1.9) < joint_n


def _close_and_release(model: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Total angle (deg) over a quasi-static 0-120-0 deg close of mounting ``seed``, and the
    flexor's travel (mm), with the sheath friction of ``model``."""
    cfg = load_rig_config("twin")
    cfg = dataclasses.replace(cfg, seed=seed)
    cfg.twin.friction.model = model
    world = World(cfg, TwinClock())
    share = cfg.finger.coupling
    top = cfg.finger.total_angle_deg[1]
    ends = tendon_excursions(top * share.dip, top * share.pip, top * share.mcp, cfg.finger)
    path = np.r_[np.linspace(0.0, 1.0, 121), np.linspace(1.0, 0.0, 121)[1:]]
    state, prev, totals = world.state, (0.0, 0.0), []
    for k in path:
        xf, xe = k * float(ends[0]), k * float(ends[1])
        gf, ge = world.friction.update(xf - prev[0], xe - prev[1], state)
        for _ in range(20):  # to the equilibrium: steps here are a hundred of the world's
            state = world.statics.solve(xf, xe, state.theta_rad, gf, ge)
        prev = (xf, xe)
        totals.append(math.degrees(float(np.sum(state.theta_rad))))
    return np.asarray(totals), path * float(ends[0])


@pytest.mark.parametrize("seed", [401, 2])
def test_the_finger_never_flexes_as_the_flexor_lets_go(seed: int) -> None:
    totals, _ = _close_and_release("stick", seed)
    release = np.diff(totals[120:])
    # The ratio is set from the joints where they were a step before: a lag of a few
    # thousandths of a degree per 0.1 mm step here, against tens of degrees of flexion before.
    assert release.max() <= 0.01, release.max()
    # The loop stays: the release path lies above the close path at mid-travel.
    assert totals[180] > totals[60] + 1.0


def test_the_dahl_state_flexes_the_finger_on_release() -> None:
    # What the stick model removes: on the high-tension mounting the Dahl ratio turns the joint
    # side up as the motor releases, and the finger closes further.
    totals, _ = _close_and_release("dahl", 401)
    assert np.max(totals[120:]) > totals[120] + 5.0
