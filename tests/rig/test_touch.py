"""Touch geometry, contact detection and the joint update of calibration by touch."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rig.config import default_rig
from rig.estimator.session_calibration import SessionPrior
from rig.kinematics import forward_kinematics, joint_angles_from_total
from rig.touch import Mounting, axis, contact_jacobian, contact_position_mm, first_contact_point
from rig.touch_calibration import (
    JOINT_TARGETS,
    TOTAL_TARGET,
    Contact,
    TouchData,
    TouchError,
    choose_postures,
    detect_contact,
    expected_sd,
    fit_touch,
)

RIG = default_rig()
TOUCH = RIG.stage.touch
FINGER = RIG.finger


def test_the_straight_finger_meets_the_pad_at_its_tip_less_the_origin():
    # Straight: the sphere's nearest point to the pad is the link's end, on the x axis.
    u = axis(TOUCH)
    length = sum(FINGER.link_lengths_mm.as_tuple())
    centre = np.array([length - TOUCH.tip_radius_mm, 0.0])
    expected = float((centre - TOUCH.origin_mm) @ u - TOUCH.tip_radius_mm)
    assert contact_position_mm([0.0, 0.0, 0.0], FINGER, TOUCH) == pytest.approx(expected)
    assert first_contact_point([0.0, 0.0, 0.0], FINGER, TOUCH, 8.0)[0] == "tip"


def test_a_mounting_offset_moves_the_contact_by_its_component_along_the_axis():
    th = joint_angles_from_total(60.0, FINGER)
    m = Mounting(0.4, -0.3, 0.0)
    du = 0.4 * math.cos(math.radians(TOUCH.axis_deg)) - 0.3 * math.sin(math.radians(TOUCH.axis_deg))
    shift = contact_position_mm(th, FINGER, TOUCH, m) - contact_position_mm(th, FINGER, TOUCH)
    assert float(shift) == pytest.approx(du, abs=1e-9)


def test_the_jacobian_matches_a_finite_step_of_the_forward_kinematics():
    th = np.array([20.0, 25.0, 30.0])
    jac = contact_jacobian(th, FINGER, TOUCH)
    for j in range(3):
        e = np.zeros(3)
        e[j] = 0.5
        step = contact_position_mm(th + e, FINGER, TOUCH) - contact_position_mm(th, FINGER, TOUCH)
        assert float(step) == pytest.approx(0.5 * jac[j], rel=0.02, abs=1e-3)
    # The tip is where the kinematics puts it: a flexed DIP moves it towards -z.
    assert forward_kinematics(th[0], th[1], th[2], FINGER).tip[2] < 0


def _trace(contact_mm: float, k_n_per_mm: float, speed: float = 5.0, start: float = 0.0):
    rng = np.random.default_rng(3)
    t = np.arange(0, 3.0, 1 / 30)
    s = np.minimum(start + speed * np.maximum(t - 0.3, 0), 40.0)
    f = k_n_per_mm * np.maximum(s - contact_mm, 0.0) + 0.01 * rng.standard_normal(t.size)
    stop = np.flatnonzero(f > TOUCH.stop_force_n)
    if stop.size:  # the closed loop retracts
        s[stop[0] + 1 :] = s[stop[0]] - np.arange(1, t.size - stop[0]) * 0.2
        f[stop[0] + 1 :] = np.maximum(k_n_per_mm * (s[stop[0] + 1 :] - contact_mm), 0.0)
    return t, s, f


@pytest.mark.parametrize(("k", "tol_mm"), [(0.06, 0.3), (0.3, 0.1)])
def test_the_contact_is_where_the_load_turns_from_flat(k, tol_mm):
    # A yielding finger (0.06 N/mm) reaches the threshold 1 mm past the touch.
    t, s, f = _trace(4.0, k)
    c = detect_contact("touch[1]", t, s, f, TOUCH)
    assert c.position_mm == pytest.approx(4.0, abs=tol_mm)
    assert c.peak_force_n < 0.5
    # The posture is read on the approach just before the contact.
    assert (s[c.before] < c.position_mm).all()
    assert (f[c.before] < TOUCH.contact_force_n).all()


def test_the_tendon_cell_sharpens_a_soft_touch():
    t, s, f = _trace(4.0, 0.06)
    rng = np.random.default_rng(5)
    # Through the joints' lever the tendon cell sees several times the tip's load.
    tendon = 2.0 - 0.4 * np.maximum(s - 4.0, 0.0) + 0.015 * rng.standard_normal(s.size)
    alone = abs(detect_contact("touch[1]", t, s, f, TOUCH).position_mm - 4.0)
    both = abs(detect_contact("touch[1]", t, s, f, TOUCH, tendon_n=tendon).position_mm - 4.0)
    assert both < 0.1
    assert both <= alone


def test_a_tip_loaded_before_the_pad_moves_is_refused_naming_the_posture():
    t, s, f = _trace(4.0, 0.3)
    with pytest.raises(TouchError, match=r"touch\[2\]: the tip is already loaded"):
        detect_contact("touch[2]", t, s, f + 0.4, TOUCH)


def test_no_contact_within_the_travel_and_a_stalled_stage_are_told_apart():
    # The approach reaches its end and backs off at once, never loaded.
    t = np.arange(0, 3.0, 1 / 30)
    s = np.interp(t, [0.0, 0.3, 2.0, 2.5], [0.0, 0.0, 12.0, 9.0])
    f = 0.01 * np.random.default_rng(4).standard_normal(t.size)
    with pytest.raises(TouchError, match=r"touch\[3\]: no contact within the stage's travel"):
        detect_contact("touch[3]", t, s, f, TOUCH)
    # A lead screw that stops at 2 mm while the approach goes on, then backs off.
    s_stall = np.minimum(s, 2.0)
    with pytest.raises(TouchError, match=r"touch\[3\]: the stage stalled at 2.00 mm"):
        detect_contact("touch[3]", t, s_stall, f, TOUCH)


def _prior(hi: float) -> SessionPrior:
    return SessionPrior(
        knots=tuple(np.linspace(0.0, hi, 6)), curve_sd=0.1 * hi, direction_sd=0.01,
        bin_width=hi / 20, residual_sd={"camera": 0.3, "none": 0.5, "uncalibrated": 2.0},
        knot_sd=tuple(np.linspace(0.02, 0.15, 6) * hi),
    )  # fmt: skip


def test_touches_move_the_joints_towards_the_truth_along_what_they_see():
    priors = {t: _prior(40.0) for t in JOINT_TARGETS} | {TOTAL_TARGET: _prior(120.0)}
    totals = [0.0, 45.0, 70.0, 95.0]
    m = np.array([joint_angles_from_total(x, FINGER) for x in totals])
    # The session: PIP takes 15 % more than the model thinks, MCP 10 % less.
    truth = m * np.array([1.0, 1.15, 0.9])
    meas = contact_position_mm(truth, FINGER, TOUCH)
    data = TouchData(
        [Contact(f"touch[{i}]", float(v), np.array([0]), 0.3, 5) for i, v in enumerate(meas)],
        {**{t: m[:, j] for j, t in enumerate(JOINT_TARGETS)}, TOTAL_TARGET: m.sum(axis=1)},
        np.ones(len(totals)),
        {t: np.zeros(5) for t in priors},
    )
    post = fit_touch(data, priors, FINGER, TOUCH, contact_sd_mm=0.05)  # exact contacts
    assert max(abs(r) for r in post.residual_post_mm) < 0.3 * max(
        abs(r) for r in post.residual_prior_mm
    )
    after = np.stack(
        [post.fits[t].apply(m[:, j], 0.0, 1.0)[0] for j, t in enumerate(JOINT_TARGETS)], axis=1
    )
    # Nearer the truth at the touched postures than the deployed estimate, in the tip's
    # coordinate along the axis (what a touch measures; the rest goes to the mounting).
    err_before = np.abs(contact_position_mm(m, FINGER, TOUCH) - meas)
    err_after = np.abs(contact_position_mm(after, FINGER, TOUCH) - meas)
    assert err_after.sum() < 0.7 * err_before.sum()
    # The posterior is tighter than the prior where touches were made.
    sd_post = np.sqrt(np.diag(np.asarray(post.fits["theta_mcp_deg"].cov))[:6])
    assert (sd_post[1:] < np.asarray(priors["theta_mcp_deg"].knot_sd)[1:]).any()


def test_postures_are_chosen_by_what_they_identify():
    priors = {t: _prior(40.0) for t in JOINT_TARGETS} | {TOTAL_TARGET: _prior(120.0)}
    cands = [45.0, 90.0]
    chosen = choose_postures(cands, 3, priors, FINGER, TOUCH)
    assert chosen == [0.0, 45.0, 90.0]
    # Each added touch lowers the total's expected posterior sd, and the first flexed pick is
    # the better single posture of the two.
    sd = [expected_sd(chosen[:k], priors, FINGER, TOUCH)[TOTAL_TARGET] for k in (1, 3)]
    assert sd[0] > sd[1]
    one = {c: expected_sd([0.0, c], priors, FINGER, TOUCH)[TOTAL_TARGET] for c in cands}
    assert min(one.values()) < sd[0]


def _touches(m: np.ndarray, truth: np.ndarray, priors: dict) -> TouchData:
    meas = contact_position_mm(truth, FINGER, TOUCH)
    return TouchData(
        [Contact(f"touch[{i}]", float(v), np.array([0]), 0.3, 5) for i, v in enumerate(meas)],
        {**{t: m[:, j] for j, t in enumerate(JOINT_TARGETS)}, TOTAL_TARGET: m.sum(axis=1)},
        np.ones(len(m)),
        {t: np.zeros(5) for t in priors},
    )


def test_which_joint_takes_a_touch_does_not_follow_the_training_sessions_spread():
    # Four sessions cannot tell which joint a new mounting shifts: swapping the PIP and MCP
    # spreads of the prior (their rests alike) must not move the update between them.
    totals = [0.0, 50.0, 75.0, 95.0]
    m = np.array([joint_angles_from_total(x, FINGER) for x in totals])
    truth = m * np.array([0.9, 0.95, 1.3])  # the error is MCP's
    wide, narrow = _prior(40.0), dataclasses.replace(_prior(40.0), knot_sd=(0.8, *(0.5,) * 5))
    one = {"theta_dip_deg": narrow, "theta_pip_deg": wide, "theta_mcp_deg": narrow}
    other = {"theta_dip_deg": narrow, "theta_pip_deg": narrow, "theta_mcp_deg": wide}
    fits = []
    for joints in (one, other):
        priors = joints | {TOTAL_TARGET: _prior(120.0)}
        fits.append(fit_touch(_touches(m, truth, priors), priors, FINGER, TOUCH).fits)
    for t in JOINT_TARGETS:
        np.testing.assert_allclose(fits[0][t].weights, fits[1][t].weights, atol=1e-9)
    # And MCP, which erred, moves towards the truth at the flexed touches.
    shift = fits[0]["theta_mcp_deg"].apply(m[:, 2], 0.0, 1.0)[0] - m[:, 2]
    assert (shift[1:] > 0).all()


def test_the_rest_touch_measures_the_finger_s_sag_at_rest():
    # The model reads 0 at rest where the finger sags 3 deg in MCP (the sessions' rest curves
    # spread 3 deg there): the rest touch sees it, the rest's pin must not hold it at zero.
    sag = dataclasses.replace(_prior(40.0), knot_sd=(3.0, *_prior(40.0).knot_sd[1:]))
    priors = {t: _prior(40.0) for t in JOINT_TARGETS[:2]} | {"theta_mcp_deg": sag}
    priors |= {TOTAL_TARGET: _prior(120.0)}
    m = np.zeros((1, 3))
    truth = np.array([[0.0, 0.0, 3.0]])
    post = fit_touch(_touches(m, truth, priors), priors, FINGER, TOUCH, contact_sd_mm=0.05)
    assert post.fits["theta_mcp_deg"].weights[0] > 1.5
