"""Computed-torque joint control on the twin (thesis ch. IV 2, eq. 27, Fig. 30)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rig.config import ConfigError, default_rig
from rig.controllers.chain import computed_torque
from rig.controllers.chain.loop import torque_limits
from rig.dynamics import JOINT_NAMES
from tests.helpers.controllers_support import controller_params

#: The seed: "the manipulator follows well with the error less than 0.1 degree" (Fig. 30).
THESIS_ERROR_DEG = 0.1


@pytest.fixture(scope="module")
def default_runs() -> dict[int, computed_torque.ControlRun]:
    params = controller_params("computed_torque")
    return {seed: computed_torque.run_closed_loop(params, default_rig(), seed) for seed in (0, 1)}


@pytest.mark.parametrize("seed", [0, 1])
def test_thesis_trajectory_tracked_within_a_tenth_of_a_degree(
    default_runs: dict[int, computed_torque.ControlRun], seed: int
) -> None:
    run = default_runs[seed]
    assert run.stopped_reason is None
    assert run.metrics["max_error_deg"] < THESIS_ERROR_DEG
    # The thesis's trajectory was really followed: MCP and PIP end at 10 deg, abduction and DIP 0.
    final = {name: run.traces[f"{name}_deg"][-1] for name in JOINT_NAMES}
    assert final["mcp"] == pytest.approx(10.0, abs=0.01)
    assert final["pip"] == pytest.approx(10.0, abs=0.01)
    assert abs(final["abd"]) < 0.01 and abs(final["dip"]) < 0.01
    # The plant differs from the model (seeded mass error), so the loop had something to reject.
    assert run.metrics["max_settle_error_deg"] > 0.01


def test_seeds_draw_different_plants(default_runs: dict[int, computed_torque.ControlRun]) -> None:
    assert default_runs[0].extra["plant_masses_kg"] != default_runs[1].extra["plant_masses_kg"]
    assert default_runs[0].metrics["max_error_deg"] != default_runs[1].metrics["max_error_deg"]


def test_torques_stay_inside_the_tendon_limits(
    default_runs: dict[int, computed_torque.ControlRun],
) -> None:
    limits = torque_limits(default_rig())
    for run in default_runs.values():
        for name, lim in zip(JOINT_NAMES, limits, strict=True):
            assert np.abs(run.traces[f"tau_{name}_nmm"]).max() <= lim.high * 1e3 + 1e-9


def test_thesis_law_with_the_exact_model_meets_the_thesis_figure() -> None:
    # Eq. 27 as printed (no integral term) on a plant equal to the model, as in the thesis.
    params = controller_params("computed_torque", ki_1_s3=0.0, plant_mass_error=0.0)
    run = computed_torque.run_closed_loop(params, default_rig(), 0)
    assert run.stopped_reason is None
    assert run.metrics["max_error_deg"] < THESIS_ERROR_DEG


def test_same_seed_same_numbers() -> None:
    params = controller_params("computed_torque", duration_s=0.6)
    a = computed_torque.run_closed_loop(params, default_rig(), 3)
    b = computed_torque.run_closed_loop(params, default_rig(), 3)
    assert a.metrics == b.metrics and np.isfinite(a.metrics["max_error_deg"])
    np.testing.assert_array_equal(a.traces["dip_deg"], b.traces["dip_deg"])


def test_demanding_reference_is_clamped_to_the_torque_limits() -> None:
    # 60 deg of MCP in 50 ms needs far more than 5 N x 6.9 mm: the command saturates.
    params = controller_params(
        "computed_torque", end_deg=[0.0, 60.0, 0.0, 0.0], move_s=0.05, settle_s=0.0, duration_s=0.2
    )
    run = computed_torque.run_closed_loop(params, default_rig(), 0)
    limit_nmm = torque_limits(default_rig())[1].high * 1e3
    assert run.metrics["clamped_commands"] > 0
    assert np.abs(run.traces["tau_mcp_nmm"]).max() == pytest.approx(limit_nmm)


def test_a_reference_outside_the_joint_ranges_is_refused() -> None:
    # Beyond the MCP operating range (80 deg): refused before the loop runs, naming the key,
    # rather than capped silently at the range.
    params = controller_params("computed_torque", end_deg=[0.0, 120.0, 0.0, 0.0], duration_s=0.1)
    with pytest.raises(ConfigError, match=r"params\.end_deg\[1\]: mcp at 120 deg .* 0-80 deg"):
        computed_torque.run_closed_loop(params, default_rig(), 0)
    at_stop = controller_params("computed_torque", end_deg=[0.0, 80.0, 0.0, 0.0], duration_s=0.1)
    ref = computed_torque.run_closed_loop(at_stop, default_rig(), 0).traces["mcp_ref_deg"]
    assert ref.max() <= 80.0


@pytest.mark.parametrize(("kind", "message"), [("stale", "stale input"), ("invalid", "non-finite")])
def test_feedback_fault_stops_the_motors(kind: str, message: str) -> None:
    params = controller_params(
        "computed_torque", duration_s=1.0, feedback_fault={"kind": kind, "start_s": 0.2}
    )
    run = computed_torque.run_closed_loop(params, default_rig(), 0)
    assert run.stopped_reason is not None and message in run.stopped_reason
    timeout = params["watchdog_timeout_s"]
    assert 0.2 <= run.t_s[-1] <= 0.2 + timeout + 2.0 / params["control_hz"]
    # The last command is zero torque on every joint: motors stopped.
    assert all(run.traces[f"tau_{name}_nmm"][-1] == 0.0 for name in JOINT_NAMES)
    assert run.metrics["completed"] == 0.0


def test_joint_past_its_stop_stops_the_run() -> None:
    # A rig whose DIP stop sits at 5 deg, asked (within the 0-70 deg operating range) for 10.
    rig = default_rig()
    stops = dataclasses.replace(rig.finger.hard_stops_deg, dip=[0.0, 5.0])
    rig = dataclasses.replace(rig, finger=dataclasses.replace(rig.finger, hard_stops_deg=stops))
    params = controller_params(
        "computed_torque", end_deg=[0.0, 0.0, 0.0, 10.0], settle_s=0.0, move_s=0.5, duration_s=0.6
    )
    run = computed_torque.run_closed_loop(params, rig, 0)
    assert run.stopped_reason is not None and "joint dip" in run.stopped_reason
    assert run.traces["dip_deg"][-1] == pytest.approx(5.5, abs=0.1)
    assert run.traces["tau_dip_nmm"][-1] == 0.0


def test_ctrl_c_returns_what_was_recorded() -> None:
    def interrupt(step: int, _t_s: float) -> None:
        if step == 40:
            raise KeyboardInterrupt

    params = controller_params("computed_torque", duration_s=1.0)
    run = computed_torque.run_closed_loop(params, default_rig(), 0, on_step=interrupt)
    assert run.stopped_reason == "interrupted"
    assert len(run.t_s) == 40
    assert all(len(v) == 40 for v in run.traces.values())


def test_unknown_param_is_named() -> None:
    params = controller_params("computed_torque", kp=5.0)
    with pytest.raises(ConfigError, match=r"computed_torque.*controller\.params\.kp: unknown key"):
        computed_torque.run_closed_loop(params, default_rig(), 0)


def test_bad_param_value_is_named() -> None:
    params = controller_params("computed_torque", end_deg=[0.0, 10.0])
    with pytest.raises(ConfigError, match=r"controller\.params\.end_deg: four angles"):
        computed_torque.run_closed_loop(params, default_rig(), 0)


def test_two_pulling_tendons_cannot_give_the_joint_torques(
    default_runs: dict[int, computed_torque.ControlRun],
) -> None:
    # Holding the straight finger against its weight (palm down) needs about 9.2 N mm of MCP
    # extension, 2.7 at the PIP and 0.6 at the DIP: a shape neither tendon's arms have (the
    # extensor's are 6.9 / 4.2 / 3.4 mm), so the closest tensions leave a share of it unmade.
    run = default_runs[0]
    assert run.traces["tau_mcp_nmm"][0] == pytest.approx(-9.19, abs=0.3)
    assert run.metrics["tendon_infeasible_fraction"] > 0.9
    residual, tau = (
        run.traces["tendon_residual_nmm"],
        np.stack([run.traces[f"tau_{name}_nmm"] for name in JOINT_NAMES], axis=1),
    )
    assert np.all(residual > 0.1 * np.linalg.norm(tau, axis=1))
    for key in ("flexor_n", "extensor_n"):
        assert np.all((run.traces[key] >= 0) & (run.traces[key] <= 5.0))
