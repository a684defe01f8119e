"""Anti-slip grasping closed loop on the twin: the seed's Table 3 simulation and bottle test."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from rig.config import CONFIG_DIR, ConfigError, RigConfig, load_rig_config
from rig.controllers.grasp import run_closed_loop
from rig.controllers.lugre import reduced_plant
from rig.controllers.mrac import matched_reference
from rig.controllers.safety import ControlRun

CONTROLLER_DIR = Path(CONFIG_DIR) / "controller"


def _yaml(name: str) -> dict[str, Any]:
    return yaml.safe_load((CONTROLLER_DIR / f"{name}.yaml").read_text())


def _params(name: str, **changes: Any) -> dict[str, Any]:
    params = copy.deepcopy(_yaml(name)["params"])
    params.update(changes)
    return params


@pytest.fixture(scope="module")
def rig_cfg() -> RigConfig:
    return load_rig_config("sim")


@pytest.fixture(scope="module")
def bottle_runs(rig_cfg: RigConfig) -> dict[str, ControlRun]:
    """The three bottle runs of the seed's Fig. 16-17, once for the module (~1 s each)."""
    return {
        c: run_closed_loop(_params(f"grasp_{c}"), rig_cfg, seed=0) for c in ("mrac", "slip", "none")
    }


# --------------------------------------------------------------------------------------------
# The yaml files


def test_controller_yamls_name_their_module_and_share_one_bottle() -> None:
    bottles = []
    for name in ("grasp_mrac", "grasp_slip", "grasp_none", "grasp_table3"):
        doc = _yaml(name)
        assert doc["name"] == name and doc["module"] == "grasp"
        if doc["params"]["scenario"] == "bottle":
            bottles.append((doc["params"]["bottle"], doc["params"]["watchdog"]))
    # Three files, one experiment: the controllers must be compared on the same bottle.
    assert all(b == bottles[0] for b in bottles)


def test_table3_reference_model_is_the_matching_condition_of_its_plant() -> None:
    p = _yaml("grasp_table3")["params"]
    t3, m = p["table3"], p["mrac"]
    plant = reduced_plant(
        t3["sigma0_n_per_m"], t3["sigma3_n_s_per_m"], t3["k_n_per_m"], t3["mu"], 0.0
    )
    a_m, b_m = matched_reference(plant.a, plant.b, m["k_x0"], m["k_i0"])
    assert m["a_m"] == pytest.approx(a_m, abs=1e-3)
    assert m["b_m"] == pytest.approx(b_m, abs=1e-9)


# --------------------------------------------------------------------------------------------
# Table 3 (ch. II 4.1, Fig. 13)


def test_table3_slip_rate_reaches_zero_around_3_s_and_tracks_the_reference(
    rig_cfg: RigConfig,
) -> None:
    run = run_closed_loop(_params("grasp_table3"), rig_cfg, seed=0)
    m = run.metrics
    assert run.stopped_reason is None
    # Seed: "the time derivative of the distance reaches zero at around 3 seconds".
    assert 2.0 <= m["settle_time_s"] <= 4.5, m
    rate = np.abs(run.traces["slip_rate_mm_s"])
    assert rate[0] > 0.5  # it starts slipping (1 mm of slip, ~1 mm/s)
    assert np.all(rate[run.t_s >= m["settle_time_s"]] < m["slip_rate_tol_mm_s"])
    # "the system state x tracks the reference model state x_m at the same time"
    assert m["tracking_max_abs_after_settle_mm"] < 0.01
    assert m["tracking_rmse_mm"] < 0.1
    # The adaptive offset finds the plant's unknown Theta (= -alpha/k).
    assert m["theta_hat_final_mm"] == pytest.approx(m["theta_true_mm"], rel=0.01)
    assert run.reference == {"x_mm": "x_m_mm"}


def test_table3_integral_gain_moves_the_rest_point_but_the_slip_still_stops(
    rig_cfg: RigConfig,
) -> None:
    # With k_I(0) != 0 (matched b_m = b k_I) the integral reference term holds the slip where it
    # is instead of returning it to 0: x settles away from 0 with zero rate.
    params = _params("grasp_table3")
    b = 1.5 * 14.0 / 10.0
    params["mrac"] = {**params["mrac"], "k_i0": 0.5, "b_m": b * 0.5}
    run = run_closed_loop(params, rig_cfg, seed=0)
    m = run.metrics
    assert m["settle_time_s"] < 6.0
    # Not back at zero: ideally x' = (a_m - b_m) x + b_m x(0), so x settles at
    # b_m x(0) / (b_m - a_m) = 0.253 mm.
    a_m = params["mrac"]["a_m"]
    expected_mm = b * 0.5 * 1.0 / (b * 0.5 - a_m)
    assert m["final_x_mm"] == pytest.approx(expected_mm, rel=0.02)
    assert m["tracking_max_abs_after_settle_mm"] < 0.01


# --------------------------------------------------------------------------------------------
# The bottle (ch. II 4.2, Figs. 16-17)


def test_mrac_keeps_the_slip_rate_within_0_2_mm_s_after_the_first_impact(
    bottle_runs: dict[str, ControlRun],
) -> None:
    run = bottle_runs["mrac"]
    m = run.metrics
    assert run.stopped_reason is None
    assert m["dropped"] == 0.0 and m["final_mass_kg"] == pytest.approx(0.5)
    assert m["max_abs_slip_rate_after_impact_mm_s"] <= 0.2, m
    # The impact itself does make it slip: the window is not hiding a quiet run.
    assert m["max_abs_slip_rate_mm_s"] > 1.0
    # The grip rose with the load instead of sitting at the clamp.
    assert 1.5 < m["final_grip_force_n"] < 5.0
    assert run.reference["sensor_slip_mm"] == "reference_slip_mm"


def test_without_control_the_bottle_slips_off_the_pad(bottle_runs: dict[str, ControlRun]) -> None:
    run = bottle_runs["none"]
    m = run.metrics
    assert m["dropped"] == 1.0
    assert run.traces["slip_mm"][-1] > 20.0  # rig.tactile.pad_length_mm
    assert "dropped" in (run.stopped_reason or "")
    # It held the 300 g and dropped as pebbles came in (seed: after ~20 s).
    assert 5.0 < m["drop_time_s"] < 22.0
    assert np.all(run.traces["grip_command_n"] == 1.5)


def test_slip_compensation_sits_between_mrac_and_no_control(
    bottle_runs: dict[str, ControlRun],
) -> None:
    mrac, slip, none = (bottle_runs[c].metrics for c in ("mrac", "slip", "none"))
    assert slip["dropped"] == 0.0
    assert mrac["slip_mm"] < slip["slip_mm"] < none["slip_mm"]
    # none has no samples after the impact window only if it dropped early; compare overall.
    assert mrac["max_abs_slip_rate_after_impact_mm_s"] < slip["max_abs_slip_rate_after_impact_mm_s"]
    assert slip["max_abs_slip_rate_after_impact_mm_s"] < none["max_abs_slip_rate_mm_s"]
    assert mrac["max_friction_utilisation"] < slip["max_friction_utilisation"] < 1.0


def test_commands_stay_inside_the_gripper_limits(
    bottle_runs: dict[str, ControlRun], rig_cfg: RigConfig
) -> None:
    assert rig_cfg.gripper is not None
    lo, hi = rig_cfg.gripper.force_limits_n
    for run in bottle_runs.values():
        cmd = run.traces["grip_command_n"]
        assert np.all((cmd >= lo) & (cmd <= hi))


def test_the_sensed_slip_follows_the_pad_through_the_calibration(
    bottle_runs: dict[str, ControlRun],
) -> None:
    # The controller's x comes from intensity only (plus the gripper's force reading); it must
    # match the twin's true pad deformation to well under the 0.33 mm the pour adds.
    run = bottle_runs["mrac"]
    tr = run.traces
    ok = run.t_s > 3.0
    true = tr["pad_deformation_mm"][ok] - tr["pad_deformation_mm"][0]
    err = np.abs(tr["sensor_slip_mm"][ok] - true)
    assert np.nanmedian(err) < 0.02
    assert true.max() > 0.3


def test_clamped_commands_freeze_the_adaptation(rig_cfg: RigConfig) -> None:
    cfg = copy.deepcopy(rig_cfg)
    assert cfg.gripper is not None
    cfg.gripper.force_limits_n = [0.5, 2.0]
    run = run_closed_loop(_params("grasp_mrac"), cfg, seed=0)
    assert np.nanmax(run.traces["grip_command_n"]) <= 2.0
    assert run.metrics["commands_clamped_n"] > 0
    # Unclamped, Theta_hat climbs past 3.5 N over the pour; frozen at the limit it stays near it.
    assert run.extra["mrac_final"]["theta"] < 2.3
    assert run.metrics["dropped"] == 0.0  # 2 x 1.5 x 2 N still holds 500 g


def test_same_seed_same_run_other_seed_other_noise(rig_cfg: RigConfig) -> None:
    params = _params("grasp_mrac", duration_s=4.0)
    a = run_closed_loop(params, rig_cfg, seed=3)
    b = run_closed_loop(params, rig_cfg, seed=3)
    c = run_closed_loop(params, rig_cfg, seed=4)
    for name in a.traces:
        np.testing.assert_array_equal(a.traces[name], b.traces[name])
    assert not np.array_equal(a.traces["intensity_ratio"], c.traces["intensity_ratio"])


# --------------------------------------------------------------------------------------------
# Safety: watchdog, Ctrl-C, bad parameters


@pytest.mark.parametrize(
    ("kind", "expect"), [("stale", "stale input"), ("invalid", "non-finite sample")]
)
def test_a_stale_or_invalid_tactile_stream_stops_the_loop_holding_the_grip(
    rig_cfg: RigConfig, kind: str, expect: str
) -> None:
    params = _params("grasp_mrac", duration_s=10.0, fault={"kind": kind, "at_s": 5.0})
    run = run_closed_loop(params, rig_cfg, seed=0)
    reason = run.stopped_reason or ""
    assert reason.startswith("watchdog:") and expect in reason, reason
    period = 1.0 / 6.0
    timeout = params["watchdog"]["timeout_s"]
    # Tripped at the first control step after the fault has lasted its tolerance.
    assert 5.0 < run.t_s[-1] <= 5.0 + timeout + period + 1e-9
    cmd = run.traces["grip_command_n"]
    held = float(cmd[-1])
    assert f"holds {held:.3f} N" in reason
    # Nothing new was commanded once the samples went bad (the gripper keeps that grip).
    assert np.all(cmd[run.t_s >= 5.0] == held)
    # And the same run without the fault goes on to its end.
    clean = run_closed_loop(_params("grasp_mrac", duration_s=6.0), rig_cfg, seed=0)
    assert clean.stopped_reason is None and clean.t_s[-1] == pytest.approx(6.0)


@pytest.mark.parametrize("name", ["grasp_mrac", "grasp_table3"])
def test_ctrl_c_returns_the_partial_run(rig_cfg: RigConfig, name: str) -> None:
    def hook(_step: int, t_s: float) -> None:
        if t_s >= 3.0:
            raise KeyboardInterrupt

    run = run_closed_loop(_params(name, duration_s=10.0), rig_cfg, seed=0, on_step=hook)
    assert run.stopped_reason == "interrupted"
    assert 2.5 < run.t_s[-1] < 3.0
    for trace in run.traces.values():
        assert trace.shape == run.t_s.shape
    assert math.isfinite(run.metrics["slip_mm" if "slip_mm" in run.metrics else "final_x_mm"])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            {"mrac": {"a_m": -2.0, "b_m": -2.0, "gamma": [1.0, 1.0, 1.0], "a_mm": 1}},
            "controller.params.mrac.a_mm: unknown key",
        ),
        ({"mrac": None}, "controller.params.mrac: missing"),
        (
            {"mrac": {"a_m": 1.0, "b_m": 0.0, "gamma": [1.0, 1.0, 1.0]}},
            "controller.params.mrac.a_m: must be < 0",
        ),
        ({"controller": "pid"}, "controller.params.controller: must be one of"),
        ({"bottle": None}, "controller.params.bottle: missing"),
    ],
)
def test_bad_params_name_the_key(rig_cfg: RigConfig, change: dict[str, Any], message: str) -> None:
    params = _params("grasp_mrac", **change)
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        run_closed_loop(params, rig_cfg, seed=0)


def test_bottle_needs_the_tactile_and_gripper_sections(rig_cfg: RigConfig) -> None:
    cfg = copy.deepcopy(rig_cfg)
    cfg.tactile = None
    with pytest.raises(ConfigError, match=r"rig\.tactile"):
        run_closed_loop(_params("grasp_mrac"), cfg, seed=0)


def test_the_bottle_refuses_a_hardware_rig_it_has_no_driver_for() -> None:
    hw = load_rig_config("hardware")
    with pytest.raises(ConfigError, match="twin only"):
        run_closed_loop(_params("grasp_mrac"), hw, seed=0)
    # The Table 3 simulation needs no device and runs whatever the rig.
    assert run_closed_loop(_params("grasp_table3"), hw, seed=0).stopped_reason is None
