"""Task-space control along the thesis's surface (thesis ch. IV 2, eqs. 28-29, Figs. 31-35)."""

from __future__ import annotations

import numpy as np
import pytest

from rig.config import ConfigError, default_rig
from rig.controllers.chain import task_space
from rig.controllers.safety import ControlRun
from rig.dynamics import FingerDynamics
from tests.helpers.controllers_support import controller_params

#: A shorter sweep of the same path keeps the test to a few seconds.
FAST = {"period_s": 1.5, "duration_s": 1.8}


def thesis_equivalent_bound_mm(run: ControlRun) -> float:
    """The thesis's joint-space accuracy (0.1 deg, Fig. 30) seen at the tip.

    The thesis gives no task-space number (Figs. 33-35 are missing), so the bound is what a
    0.1 deg joint error can move the tip along the run: ``max_t ||J(q(t))||_2 * 0.1 deg``.
    """
    dyn = FingerDynamics.from_config(default_rig().finger)
    gains = [np.linalg.norm(dyn.tip_jacobian(q), 2) for q in run.extra["q_rad"][::10]]
    return float(max(gains) * np.radians(0.1) * 1e3)


@pytest.fixture(scope="module")
def planar_run() -> ControlRun:
    return task_space.run_closed_loop(controller_params("task_space", **FAST), default_rig(), 0)


def test_tip_follows_the_surface_path(planar_run: ControlRun) -> None:
    run = planar_run
    assert run.stopped_reason is None
    bound = thesis_equivalent_bound_mm(run)
    assert 0.1 < bound < 0.5  # a tip about 0.1-0.2 m from the joints: sanity of the bound
    assert run.metrics["max_error_mm"] < bound
    assert run.metrics["max_surface_residual_mm"] < bound
    # The path was really covered: x from 20 to 30 mm and back, z on the thesis's surface.
    tracking = run.t_s >= controller_params("task_space")["settle_s"]
    assert run.traces["x_mm"][tracking].min() == pytest.approx(20.0, abs=0.01)
    assert run.traces["x_mm"][tracking].max() == pytest.approx(30.0, abs=0.01)
    x_m = run.traces["x_mm"] / 1e3
    z_surface_mm = (-13.7 * x_m**2 + 0.003053 * x_m + 0.072) * 1e3
    np.testing.assert_allclose(run.traces["z_mm"], z_surface_mm, atol=bound)
    assert np.ptp(run.traces["z_mm"]) > 5.0  # it moved along the curve, not along a line
    # Every joint stayed inside its operating range.
    assert run.metrics["min_joint_margin_deg"] > 0.0


def test_sideways_path_uses_the_abduction_joint() -> None:
    params = controller_params("task_space", y_amplitude_m=0.003, **FAST)
    run = task_space.run_closed_loop(params, default_rig(), 1)
    assert run.stopped_reason is None
    assert run.traces["y_mm"].max() == pytest.approx(3.0, abs=0.01)
    assert np.abs(run.traces["abd_deg"]).max() > 2.0
    assert run.metrics["max_error_mm"] < thesis_equivalent_bound_mm(run)


def test_task_space_torque_gives_the_commanded_tip_acceleration() -> None:
    # Eqs. 28-29 on the exact model: xdd = J qdd + Jdot qd equals u, and the null-space torque
    # changes the joint motion without touching the tip.
    dyn = FingerDynamics.from_config(default_rig().finger)
    rng = np.random.default_rng(0)
    q = np.radians([2.0, 70.0, 60.0, 50.0])
    qd = rng.uniform(-1.0, 1.0, 4)
    u = np.array([0.3, -0.1, 0.5])
    results = []
    for tau0 in (np.zeros(4), rng.uniform(-1e-3, 1e-3, 4)):
        tau = task_space.task_space_torque(dyn, q, qd, u, tau0)
        qdd = dyn.forward_dynamics(q, qd, tau)
        xdd = dyn.tip_jacobian(q) @ qdd + dyn.tip_jacobian_dot_qd(q, qd)
        np.testing.assert_allclose(xdd, u, atol=1e-9)
        results.append(qdd)
    assert np.abs(results[0] - results[1]).max() > 1e-3


def test_unreachable_path_is_refused_by_name() -> None:
    # x = 60 mm on the surface lies outside the operating ranges.
    params = controller_params("task_space", x_range_m=[0.06, 0.065], **FAST)
    with pytest.raises(ConfigError, match=r"task_space.*not reachable.*x_range_m"):
        task_space.run_closed_loop(params, default_rig(), 0)


def test_path_reference_lies_on_the_surface_with_consistent_derivatives() -> None:
    p = task_space.parse_params(
        task_space.TaskSpaceParams, controller_params("task_space", y_amplitude_m=0.002), "ts"
    )
    t = np.linspace(0.4, 3.0, 300)
    pos, vel, acc = task_space.path_reference(t, p)
    np.testing.assert_allclose(pos[:, 2], task_space.surface_z_m(pos[:, 0], p.surface_p))
    dt = 1e-6
    pos_p, vel_p, _ = task_space.path_reference(t + dt, p)
    pos_m, vel_m, _ = task_space.path_reference(t - dt, p)
    np.testing.assert_allclose(vel, (pos_p - pos_m) / (2 * dt), atol=1e-7)
    np.testing.assert_allclose(acc, (vel_p - vel_m) / (2 * dt), atol=1e-5)


def test_two_pulling_tendons_cannot_give_the_task_space_torques(planar_run: ControlRun) -> None:
    # Curled (MCP 76, PIP 56, DIP 58 deg), the weight and the self-motion damping ask for about
    # 0.6 N mm on the DIP while the MCP's torque swings through zero: two tendons that cross
    # every joint cannot shape that, at any step.
    m = planar_run.metrics
    assert len(planar_run.traces["flexor_n"]) == len(planar_run.t_s)
    assert m["tendon_infeasible_fraction"] > 0.9
    assert m["tendon_residual_max_nmm"] >= m["tendon_residual_rms_nmm"] > 0.3
    assert 0.0 < m["flexor_max_n"] <= 5.0 and 0.0 < m["extensor_max_n"] <= 5.0
