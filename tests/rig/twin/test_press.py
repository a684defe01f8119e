"""The press with the finger yielding (``twin.contact.torque_enabled``): the pad law and the
finger's statics solved together, checked against the kinematics module's own geometry."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from rig.config import load_rig_config
from rig.interfaces import SURFACES
from rig.kinematics import forward_kinematics, tendon_commands_from_total
from rig.twin import run_sweep
from rig.twin.contact import contact_force_n, force_components_n, solve_pressed_tip
from rig.twin.finger import FingerState, FingerStatics
from tests.helpers.twin_rig import QUIET, started_rig, twin_config


def _total_for_mcp_deg(mcp_deg: float) -> float:
    """Total flexion at which the coupling puts the MCP at ``mcp_deg`` (the press protocol's)."""
    w = load_rig_config("twin").finger.coupling.as_tuple()
    return mcp_deg * sum(w) / w[2]


#: The thesis's press postures, MCP 0, 10 and 30 deg (ch. VI 3.1, Figure 60).
PRESS_TOTALS_DEG = tuple(_total_for_mcp_deg(m) for m in (0.0, 10.0, 30.0))


def _statics(seed: int = 3) -> tuple[FingerStatics, Any, Any]:
    """The session's statics, its rig config and its (perturbed) finger geometry."""
    cfg = twin_config(seed, **QUIET, twin__contact__torque_enabled=True)
    world = started_rig(cfg).world  # type: ignore[attr-defined]
    return world.statics, cfg, world.finger


def _free(statics: FingerStatics, total_deg: float) -> tuple[FingerState, float, float]:
    """The unloaded finger at a commanded total, converged (the twin's steps warm-start it)."""
    _, xf, xe = tendon_commands_from_total(np.array([total_deg]))
    xf, xe = float(xf[0]), float(xe[0])
    state = statics.solve(xf, xe, np.zeros(3))
    for _ in range(20):
        state = statics.solve(xf, xe, state.theta_rad)
    return state, xf, xe


def _tip_xz(theta_rad: np.ndarray, finger: Any) -> np.ndarray:
    pose = forward_kinematics(*np.degrees(theta_rad), finger=finger)
    return np.asarray(pose.tip, dtype=np.float64)[[0, 2]]


def test_every_stage_surface_but_none_has_a_contact_stiffness() -> None:
    stiffness = load_rig_config("twin").twin.contact.stiffness_n_per_mm
    assert (*(f.name for f in dataclasses.fields(stiffness)), "none") == SURFACES
    assert contact_force_n(1.0, "none", load_rig_config("twin").twin.contact) == 0.0


@pytest.mark.parametrize("surface", ["soft", "hard"])
@pytest.mark.parametrize("total_deg", PRESS_TOTALS_DEG[1:])
def test_press_force_is_the_pad_law_and_balances_the_joints(surface: str, total_deg: float):
    statics, cfg, finger = _statics()
    contact = cfg.twin.contact
    free, xf, xe = _free(statics, total_deg)
    stage_mm = 2.0
    press = solve_pressed_tip(statics, free, xf, xe, (1.0, 1.0), stage_mm, surface, contact)
    u = np.asarray(force_components_n(1.0, contact))
    # The compression from the kinematics module's tip, not the solver's own geometry.
    deflection = float(
        (_tip_xz(press.state.theta_rad, finger) - _tip_xz(free.theta_rad, finger)) @ u
    )
    assert 0.5 < deflection < stage_mm
    assert press.deflection_mm == pytest.approx(deflection, abs=1e-9)
    assert press.force_n == pytest.approx(
        contact_force_n(stage_mm - deflection, surface, contact), rel=1e-9, abs=1e-12
    )
    # The pad in series with the yielding finger pushes less than the pad alone.
    assert press.force_n < 0.5 * contact_force_n(stage_mm, surface, contact)

    # Joint balance: springs and tendons against J_tip^T F, the tip torque by finite
    # differences of forward kinematics (work of F along the tip's motion).
    tendons = statics.residual_nmm(press.state, xf, xe)  # K theta - tau_tendons
    h = 1e-6
    tau_tip = np.empty(3)
    for j in range(3):
        dth = np.zeros(3)
        dth[j] = h
        dp = _tip_xz(press.state.theta_rad + dth, finger) - _tip_xz(
            press.state.theta_rad - dth, finger
        )
        tau_tip[j] = press.force_n * float(dp @ u) / (2 * h)
    lo, hi = statics.lo, statics.hi
    th = press.state.theta_rad
    for j in range(3):
        imbalance = tendons[j] - tau_tip[j]
        if lo[j] < th[j] < hi[j]:
            assert abs(imbalance) < 1e-5, (j, imbalance)
        elif th[j] <= lo[j]:
            assert imbalance > -1e-5  # the lower stop holds the joint against the load
        else:
            assert imbalance < 1e-5


@pytest.mark.parametrize("surface", ["soft", "hard"])
def test_press_force_stays_within_the_thesis_3_n_at_4_mm(surface: str):
    statics, cfg, _ = _statics()
    contact = cfg.twin.contact
    presses = []
    for total in (*PRESS_TOTALS_DEG, 40.0, 60.0, 100.0, 120.0):
        free, xf, xe = _free(statics, total)
        presses.append(solve_pressed_tip(statics, free, xf, xe, (1.0, 1.0), 4.0, surface, contact))
    forces = [p.force_n for p in presses]
    # Thesis abstract: at most 3 N on the tactile tip; ch. VI 3.1: over 0-4 mm of stage travel.
    assert max(forces) <= 3.0 + 1e-3
    # Straight, the finger's weight sags it off its stops (the MCP by a degree or two); the
    # press pushes it back onto them and the pad alone takes the rest of the travel.
    # Flexed, the finger's compliance is in series and the force falls well below.
    straight = presses[0]
    assert np.all(straight.state.theta_rad <= statics.lo + 1e-12)
    assert 0.2 < straight.deflection_mm < 2.0
    pad_alone = contact_force_n(4.0 - straight.deflection_mm, surface, contact)
    assert straight.force_n == pytest.approx(pad_alone, rel=1e-6)
    assert max(forces[1:]) < 1.0 < straight.force_n


def _press_run(surface: str, torque: bool, stage_mm: list[float], seed: int = 5):
    cfg = twin_config(seed, **QUIET, twin__contact__torque_enabled=torque)
    rig = started_rig(cfg)
    return run_sweep(
        rig, [PRESS_TOTALS_DEG[2]] * len(stage_mm), dwell_s=0.8, control_hz=50,
        surface=surface, stage_mm=stage_mm, start=False,
    )  # fmt: skip


def test_deflection_grows_with_travel_and_is_zero_without_contact():
    stage = [0.0, 1.0, 2.0, 3.0, 4.0]
    res = _press_run("hard", True, stage)
    travel, compression = res.steps("stage_mm"), res.steps("contact_depth_mm")
    force = res.steps("force_n")
    ends = [(i + 1) * len(travel) // len(stage) - 1 for i in range(len(stage))]
    assert np.allclose(travel[ends], stage)  # 0.8 s at 2 mm/s: each 1 mm step reached
    deflection = travel[ends] - compression[ends]
    assert deflection[0] == 0.0 and force[ends][0] == 0.0
    assert np.all(np.diff(deflection) > 0.2)
    assert np.all(np.diff(force[ends]) > 0.0)
    # Without a surface the stage touches nothing: the finger is where it is with the torque
    # off, and the torque-off press leaves the angles alone (the thesis's observation).
    none = _press_run("none", True, stage)
    off = _press_run("hard", False, stage)
    angles = [f"theta_{j}_deg" for j in ("dip", "pip", "mcp")]
    for key in angles:
        assert np.allclose(none.steps(key), off.steps(key), atol=1e-9)
    assert np.all(none.steps("force_n") == 0.0)
    assert np.allclose(off.steps("contact_depth_mm"), off.steps("stage_mm"))
    assert np.ptp(off.steps("theta_total_deg")[ends[0] :]) < 1e-9
    # The press moved the finger by several degrees (what the motors do not see).
    moved = np.abs(res.steps("theta_pip_deg")[ends[-1]] - off.steps("theta_pip_deg")[ends[-1]])
    assert moved > 5.0


def test_press_is_deterministic_and_off_by_default():
    assert load_rig_config("twin").twin.contact.torque_enabled is False
    stage = [0.0, 2.5]
    a, b = _press_run("soft", True, stage), _press_run("soft", True, stage)
    steps_a = [r for r in a.truth if r["source"] == "step"]
    steps_b = [r for r in b.truth if r["source"] == "step"]
    assert steps_a == steps_b
    assert max(r["force_n"] for r in steps_a) > 0.05
