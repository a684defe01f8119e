"""Two tendons that only pull: the tensions a joint torque needs, and a law that commands them."""

from __future__ import annotations

import numpy as np
import pytest

from rig.config import ConfigError, load_rig_config
from rig.controllers.chain import computed_torque_tendon as ctt
from rig.controllers.chain.tendons import (
    TendonMap,
    box_least_squares,
    tendon_report,
    tendon_tensions,
)
from rig.twin.finger import FingerStatics
from tests.helpers.controllers_support import controller_params

CFG = load_rig_config("twin")
F_MAX = CFG.motor.max_tendon_force_n


def test_box_least_squares_is_the_constrained_optimum() -> None:
    # Against a brute-force grid over the box, on random problems (one batched call).
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(40, 4, 2)), 3.0 * rng.normal(size=(40, 4))
    x, miss = box_least_squares(a, b, 0.0, 1.0)
    assert np.all((x >= 0.0) & (x <= 1.0))
    np.testing.assert_allclose(miss, np.einsum("kmi,ki->km", a, x) - b, atol=1e-12)
    grid = np.linspace(0.0, 1.0, 201)
    gx, gy = np.meshgrid(grid, grid)
    for k in range(len(a)):
        cost = (
            (a[k, :, 0, None, None] * gx + a[k, :, 1, None, None] * gy - b[k, :, None, None]) ** 2
        ).sum(0)
        assert np.sum(miss[k] ** 2) <= cost.min() + 1e-9


def test_tensions_are_found_where_they_exist_and_missed_where_not() -> None:
    tendons = TendonMap.from_config(CFG)
    q = np.radians([0.0, 30.0, 20.0, 10.0])  # abd, MCP, PIP, DIP
    # The moment arms are the statics' own (the twin's inlined Table 6 geometry).
    statics = FingerStatics(CFG.finger, np.ones(3), 1.0, 4)
    _, _, jf = statics._tendon(q[:0:-1])
    arms = tendons.arms_m(q)
    np.testing.assert_allclose(arms[1:, 0], 1e-3 * jf[::-1], rtol=1e-12)
    np.testing.assert_allclose(arms[1:, 1], -1e-3 * statics.r[::-1], rtol=1e-12)
    assert not arms[0].any()  # no abduction tendon
    # A torque two tensions make is given back with those tensions.
    f_true = np.array([2.5, 1.2])
    f, miss = tendon_tensions(tendons, q, arms @ f_true)
    np.testing.assert_allclose(f, f_true, atol=1e-9)
    assert np.abs(miss).max() < 1e-12
    # One the tendons cannot make: the DIP alone flexed (both tendons cross every joint), an
    # extension beyond 5 N, and any abduction torque.
    for tau in ([0.0, 0.0, 0.0, 5e-3], [0.0, -50e-3, -30e-3, -20e-3], [1e-3, 0.0, 0.0, 0.0]):
        report = tendon_report(tendons, q[None], np.array([tau]), tolerance_frac=0.05)
        assert report.feasible[0] == 0.0, tau
        assert 0.0 <= report.flexor_n[0] <= F_MAX and 0.0 <= report.extensor_n[0] <= F_MAX


@pytest.fixture(scope="module")
def tendon_run() -> ctt.ControlRun:
    params = controller_params("computed_torque_tendon", duration_s=0.6, settle_s=0.1, move_s=0.4)
    return ctt.run_closed_loop(params, CFG, 0)


def test_the_tendon_law_commands_only_what_two_pulling_tendons_give(tendon_run) -> None:
    run = tendon_run
    assert run.stopped_reason is None and run.metrics["completed"] == 1.0
    flexor, extensor = run.traces["flexor_n"], run.traces["extensor_n"]
    assert np.all((flexor >= 0) & (flexor <= F_MAX)) and np.all(
        (extensor >= 0) & (extensor <= F_MAX)
    )
    assert run.metrics["tendon_infeasible_fraction"] == 0.0
    assert run.metrics["tendon_residual_max_nmm"] < 1e-6
    # Held against gravity and the springs: both tendons pull, a few newtons each.
    assert 1.0 < flexor.max() < F_MAX and 1.0 < extensor.max() < F_MAX


def test_the_tendon_law_tracks_worse_than_free_joint_torques(tendon_run) -> None:
    # Two tendons steer two of the three joint motions; the springs and gravity settle the
    # third, so the joint error is degrees where the joint-torque law's is tenths.
    m = tendon_run.metrics
    assert m["torque_version_completed"] == 1.0
    assert m["torque_version_rms_error_deg"] < 0.3
    assert 2.0 * m["torque_version_rms_error_deg"] < m["rms_error_deg"] < 3.0
    # The reference moved: 60 -> 90 deg of commanded total is tens of degrees of joint travel.
    dip = tendon_run.traces["dip_ref_deg"]
    assert dip[-1] - dip[0] > 10.0


def test_a_start_the_tendons_cannot_hold_is_refused() -> None:
    # At 10 deg of commanded total the sprung chain's DIP would rest below its stop.
    params = controller_params("computed_torque_tendon", start_total_deg=10.0)
    with pytest.raises(ConfigError, match=r"controller\.params\.start_total_deg: at 10 deg"):
        ctt.check_params(params, CFG)
