"""Anti-slip grasping closed loop on the twin: the thesis's Table 3 simulation and bottle test."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from rig.config import CONFIG_DIR, ConfigError, RigConfig, load_rig_config
from rig.controllers.grasp import anti_slip
from rig.controllers.grasp.anti_slip import squeeze_window_mm
from rig.controllers.grasp.mrac import matched_reference
from rig.controllers.grasp.params import parse_params
from rig.controllers.safety import ControlRun
from rig.grasp_model import reduced_plant
from rig.gripper import GripperCommandError
from rig.twin.grasp import BottleWorld
from rig.twin.gripper import TwinGripper

CONTROLLER_DIR = Path(CONFIG_DIR) / "controller"


def run_closed_loop(params: dict, rig_cfg: RigConfig, seed: int, **kw: Any) -> ControlRun:
    """The grasp loop on the twin's bottle world (its ``make_world``)."""
    return anti_slip.run_closed_loop(params, rig_cfg, seed, make_world=BottleWorld.for_rig, **kw)


def _yaml(name: str) -> dict[str, Any]:
    return yaml.safe_load((CONTROLLER_DIR / f"{name}.yaml").read_text())


def _params(name: str, **changes: Any) -> dict[str, Any]:
    params = copy.deepcopy(_yaml(name)["params"])
    params.update(changes)
    return params


@pytest.fixture(scope="module")
def rig_cfg() -> RigConfig:
    return load_rig_config("twin")


@pytest.fixture(scope="module")
def bottle_runs(rig_cfg: RigConfig) -> dict[str, ControlRun]:
    """The three bottle runs of the thesis's Fig. 16-17, once for the module (~1 s each)."""
    return {
        c: run_closed_loop(_params(f"grasp_{c}"), rig_cfg, seed=0) for c in ("mrac", "slip", "none")
    }


@pytest.fixture(scope="module")
def table3_runs(rig_cfg: RigConfig) -> dict[str, ControlRun]:
    """Table 3's plant under each controller (one yaml, ``controller`` set)."""
    return {
        c: run_closed_loop(_params("grasp_table3", controller=c), rig_cfg, seed=0)
        for c in ("mrac", "slip", "none")
    }


# --------------------------------------------------------------------------------------------
# The yaml files


def test_controller_yamls_name_their_module_and_share_one_bottle() -> None:
    bottles = []
    for name in ("grasp_mrac", "grasp_slip", "grasp_none", "grasp_table3"):
        doc = _yaml(name)
        assert doc["name"] == name and doc["module"] == "grasp.anti_slip"
        if doc["params"]["scenario"] == "bottle":
            keys = ("bottle", "watchdog", "reference", "slip_alarm_close_mm", "classifier_window_s")
            bottles.append(tuple(doc["params"][k] for k in keys))
    # Three files, one experiment: the controllers must be compared on the same bottle.
    assert all(b == bottles[0] for b in bottles)


def test_table3_reference_model_is_the_matching_condition_of_its_plant(
    rig_cfg: RigConfig,
) -> None:
    p = _yaml("grasp_table3")["params"]
    assert rig_cfg.gripper is not None
    t3, m, ref = rig_cfg.gripper.table3, p["mrac"], p["reference"]
    plant = reduced_plant(t3.sigma0_n_per_m, t3.sigma3_n_s_per_m, t3.k_n_per_m, t3.mu, 0.0)
    a_m, b_m = matched_reference(plant.a, plant.b, m["k_x0"], m["k_i0"])
    assert ref["a_m"] == pytest.approx(a_m, abs=1e-3)
    assert ref["b_m"] == pytest.approx(b_m, abs=1e-9)


def test_table3_numbers_are_rig_numbers_with_their_source(rig_cfg: RigConfig) -> None:
    # Table 3 (ch. II 4.1): sigma0 15 N/m, sigma3 10 N s/m, k 14 N/m, mu 1.5, once, in the rig
    # config, each line naming Table 3; the controller yaml no longer repeats them.
    assert rig_cfg.gripper is not None
    t3 = rig_cfg.gripper.table3
    assert (t3.sigma0_n_per_m, t3.sigma3_n_s_per_m, t3.k_n_per_m, t3.mu) == (15.0, 10.0, 14.0, 1.5)
    text = (Path(CONFIG_DIR) / "rig" / "common.yaml").read_text()
    block = text[text.index("  table3:") :].splitlines()[1:5]
    assert all("# Table 3" in line for line in block), block
    assert "sigma0_n_per_m" not in _yaml("grasp_table3")["params"]["table3"]
    # Same sign as the bottle: a wider grip slips faster (b > 0).
    assert reduced_plant(15.0, 10.0, 14.0, 1.5, 0.0).b > 0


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
    params["mrac"] = {**params["mrac"], "k_i0": 0.5}
    params["reference"] = {**params["reference"], "b_m": b * 0.5}
    run = run_closed_loop(params, rig_cfg, seed=0)
    m = run.metrics
    assert m["settle_time_s"] < 6.0
    # Not back at zero: ideally x' = (a_m - b_m) x + b_m x(0), so x settles at
    # b_m x(0) / (b_m - a_m) = 0.253 mm.
    a_m = params["reference"]["a_m"]
    expected_mm = b * 0.5 * 1.0 / (b * 0.5 - a_m)
    assert m["final_x_mm"] == pytest.approx(expected_mm, rel=0.02)
    assert m["tracking_max_abs_after_settle_mm"] < 0.01


def test_on_table3_settling_cannot_tell_a_controller_from_none(
    table3_runs: dict[str, ControlRun],
) -> None:
    # The plant is stable on its own (a = -sigma0/sigma3 = -1.5 < 0): without control the slip
    # rate reaches zero too, even sooner. That is why the checks below score what each
    # controller is for instead.
    none = table3_runs["none"].metrics
    assert none["settle_time_s"] < table3_runs["mrac"].metrics["settle_time_s"]
    # Without control x settles at -b Theta / a = 2.1 * 1 mm / 1.5 = 1.4 mm: further than it began.
    assert none["final_x_mm"] == pytest.approx(1.4, rel=0.01)


def test_on_table3_mrac_tracks_and_compensation_slips_less_than_none(
    table3_runs: dict[str, ControlRun],
) -> None:
    mrac, slip, none = (table3_runs[c].metrics for c in ("mrac", "slip", "none"))
    # MRAC is for tracking the reference model: at least 10x closer than no control (the same
    # reference model runs beside every controller).
    assert mrac["tracking_rmse_mm"] < 0.1 * none["tracking_rmse_mm"], (mrac, none)
    # Slip compensation is for slip distance: at most half of no control's.
    assert slip["slip_mm"] < 0.5 * none["slip_mm"], (slip, none)
    assert mrac["slip_mm"] < 0.5 * none["slip_mm"]
    # No breakaway in the reduced plant: nothing drops.
    assert all(math.isnan(m["drop_time_s"]) for m in (mrac, slip, none))


def test_the_reference_beside_a_controller_is_the_mrac_own(rig_cfg: RigConfig) -> None:
    # Scoring a controller against the reference model must give MRAC the same error it adapts
    # on: run MRAC, feed its x trace to a separate ReferenceModel, compare.
    from rig.controllers.grasp.mrac import ReferenceModel

    run = run_closed_loop(_params("grasp_table3", duration_s=2.0), rig_cfg, seed=0)
    p = _yaml("grasp_table3")["params"]["reference"]
    x = run.traces["x_mm"] * 1e-3
    ref = ReferenceModel(p["a_m"], p["b_m"], x[0])
    err = []
    for xk in x:
        err.append(ref.observe(float(xk)))
        ref.advance(1e-3)
    np.testing.assert_allclose(np.array(err) * 1e3, run.traces["error_mm"], atol=1e-9)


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
    assert m["clamped_commands"] == 0.0
    assert run.reference["sensor_slip_mm"] == "reference_slip_mm"


def test_without_control_the_bottle_slips_off_the_pad(bottle_runs: dict[str, ControlRun]) -> None:
    run = bottle_runs["none"]
    m = run.metrics
    assert m["dropped"] == 1.0
    assert run.traces["slip_mm"][-1] > 20.0  # rig.tactile.pad_length_mm
    assert "dropped" in (run.stopped_reason or "")
    # It held the 300 g and dropped as pebbles came in, near the full 500 g (thesis: after
    # ~20 s of a 300 -> 500 g pour).
    assert 18.0 < m["drop_time_s"] < 22.0
    assert 0.45 < m["final_mass_kg"] < 0.5
    held = _yaml("grasp_none")["params"]["bottle"]["initial_distance_mm"]
    assert np.all(run.traces["distance_command_mm"] == held)


def test_on_the_bottle_both_controllers_hold_what_no_control_drops(
    bottle_runs: dict[str, ControlRun],
) -> None:
    mrac, slip, none = (bottle_runs[c].metrics for c in ("mrac", "slip", "none"))
    # Time to drop: none drops, both controllers hold to the end of the 25 s pour.
    assert none["dropped"] == 1.0 and math.isfinite(none["drop_time_s"])
    assert math.isnan(slip["drop_time_s"]) and math.isnan(mrac["drop_time_s"])
    # Slip distance: at most a fifth of no control's (which slid off the 20 mm pad).
    assert slip["slip_mm"] < 0.2 * none["slip_mm"] and mrac["slip_mm"] < 0.2 * none["slip_mm"]
    # Tracking: the bottle's true slip follows the reference model at least 4x closer under
    # MRAC than without control. The pad's own reading cannot tell them apart: it stops
    # measuring slip once the bottle slides.
    assert mrac["tracking_rmse_mm"] < 0.25 * none["tracking_rmse_mm"], (mrac, none)
    assert mrac["sensor_tracking_rmse_mm"] > 0.5 * none["sensor_tracking_rmse_mm"]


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


def test_commands_stay_inside_the_squeeze_window(
    bottle_runs: dict[str, ControlRun], rig_cfg: RigConfig
) -> None:
    assert rig_cfg.gripper is not None
    sc = parse_params(_params("grasp_mrac")).bottle
    assert sc is not None
    lo, hi = squeeze_window_mm(sc, rig_cfg.gripper)
    # 0.5-5 N through 3 N/mm from the 70 mm contact distance.
    assert (lo, hi) == pytest.approx((70.0 - 5.0 / 3.0, 70.0 - 0.5 / 3.0))
    for run in bottle_runs.values():
        cmd = run.traces["distance_command_mm"]
        assert np.all((cmd >= lo) & (cmd <= hi))


def test_the_jaw_distance_is_commanded_at_6_hz_and_no_force_is_read(
    bottle_runs: dict[str, ControlRun],
) -> None:
    run = bottle_runs["mrac"]
    cmd = run.traces["distance_command_mm"]
    changes = run.t_s[1:][np.diff(cmd) != 0]
    assert changes.size > 20
    # Every change falls on a control step, k / 6 s.
    steps = changes * 6.0
    np.testing.assert_allclose(steps, np.round(steps), atol=6e-3)
    # The twin's gripper has no force reading to give: the rig config carries none either.
    from rig.config import GripperConfig

    assert not any("force_noise" in f or "reading" in f for f in GripperConfig.__dataclass_fields__)
    assert not hasattr(BottleWorld, "force_reading_n")


def test_one_sensor_jaw_the_other_pad_shares_the_load_by_its_stiffness(rig_cfg: RigConfig) -> None:
    # The sensor pad and the finger pad are separate contacts: stiffen the finger pad and the
    # sensor pad carries less of the bottle, so it deforms less.
    base = run_closed_loop(_params("grasp_none", duration_s=1.0), rig_cfg, seed=0)
    cfg = copy.deepcopy(rig_cfg)
    assert cfg.gripper is not None
    cfg.gripper.finger_contact.sigma0_n_per_m *= 3.0
    stiff = run_closed_loop(_params("grasp_none", duration_s=1.0), cfg, seed=0)
    z_base = base.traces["pad_deformation_mm"][-1]
    z_stiff = stiff.traces["pad_deformation_mm"][-1]
    # m g / (sigma0 + sigma0_finger): 2.943 N / 6000 vs / 12000 N/m.
    assert z_base == pytest.approx(0.3 * 9.81 / 6000.0 * 1e3, rel=0.01)
    assert z_stiff == pytest.approx(0.3 * 9.81 / 12000.0 * 1e3, rel=0.01)


def test_a_wider_grip_slips_sooner_the_sign_table3_has(
    rig_cfg: RigConfig, bottle_runs: dict[str, ControlRun]
) -> None:
    # u is the jaw distance on the bottle as y is in Table 3, and opening slips faster (b > 0).
    tight = bottle_runs["none"].metrics
    bottle = {**_yaml("grasp_none")["params"]["bottle"], "initial_distance_mm": 69.6}
    wide = run_closed_loop(_params("grasp_none", bottle=bottle), rig_cfg, seed=0).metrics
    assert wide["drop_time_s"] < tight["drop_time_s"] - 1.0


def test_the_sensed_slip_follows_the_pad_through_the_calibration(
    bottle_runs: dict[str, ControlRun],
) -> None:
    # The controller's x comes from intensity and the jaws' distance only (no force reading);
    # it must match the twin's true pad deformation to well under the 0.33 mm the pour adds.
    run = bottle_runs["mrac"]
    tr = run.traces
    ok = run.t_s > 3.0
    true = tr["pad_deformation_mm"][ok] - tr["pad_deformation_mm"][0]
    err = np.abs(tr["sensor_slip_mm"][ok] - true)
    assert np.nanmedian(err) < 0.02
    assert true.max() > 0.3


def test_clamped_commands_freeze_the_adaptation(
    rig_cfg: RigConfig, bottle_runs: dict[str, ControlRun]
) -> None:
    cfg = copy.deepcopy(rig_cfg)
    assert cfg.gripper is not None
    cfg.gripper.force_limits_n = [0.5, 2.0]
    run = run_closed_loop(_params("grasp_mrac"), cfg, seed=0)
    closest = 70.0 - 2.0 / 3.0
    assert np.nanmin(run.traces["distance_command_mm"]) >= closest - 1e-12
    assert run.metrics["clamped_commands"] > 0
    # Unclamped, Theta_hat closes past 69.0 mm over the pour; frozen at the limit it stays
    # near it.
    assert bottle_runs["mrac"].extra["mrac_final"]["theta"] < 69.2
    assert run.extra["mrac_final"]["theta"] > closest - 0.1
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
    ("kind", "expect"),
    [
        ("stale", "stale input"),
        ("invalid", "non-finite sample"),
        ("dark", "photodiode dark"),
        ("saturated", "photodiode saturated"),
    ],
)
def test_a_stale_invalid_dark_or_saturated_pad_stops_the_loop_holding_the_jaws(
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
    cmd = run.traces["distance_command_mm"]
    held = float(run.traces["distance_mm"][-1])
    assert f"jaws held at {held:.2f} mm" in reason
    # Nothing new was commanded once the samples went bad (the gripper keeps that grip).
    assert np.all(cmd[run.t_s >= 5.0] == cmd[-1])
    # And the same run without the fault goes on to its end.
    clean = run_closed_loop(_params("grasp_mrac", duration_s=6.0), rig_cfg, seed=0)
    assert clean.stopped_reason is None and clean.t_s[-1] == pytest.approx(6.0)


def test_a_gripper_that_stops_answering_stops_the_loop_and_keeps_the_run(
    rig_cfg: RigConfig,
) -> None:
    params = _params("grasp_mrac", duration_s=10.0, fault={"kind": "gripper_silent", "at_s": 5.0})
    run = run_closed_loop(params, rig_cfg, seed=0)
    reason = run.stopped_reason or ""
    assert reason.startswith("gripper:") and "no answer" in reason, reason
    # Stopped at the first control step after it went silent, everything before kept.
    assert 5.0 <= run.t_s[-1] <= 5.0 + 1.0 / 6.0 + 1e-9
    assert np.isfinite(run.traces["slip_mm"]).all()
    assert run.metrics["dropped"] == 0.0


def test_a_command_beyond_the_stroke_is_refused_with_the_key(rig_cfg: RigConfig) -> None:
    assert rig_cfg.gripper is not None
    jaws = TwinGripper(rig_cfg.gripper, 40.0)
    with pytest.raises(
        GripperCommandError, match=r"90\.000 mm is beyond the stroke \[0\.0, 85\.0\]"
    ):
        jaws.move(90.0)
    assert jaws.target_mm == 40.0  # nothing sent
    # A scenario whose squeeze window leaves the stroke never starts.
    bottle = {**_yaml("grasp_mrac")["params"]["bottle"], "contact_distance_mm": 86.0}
    bottle["initial_distance_mm"] = 85.5
    with pytest.raises(ConfigError, match=r"bottle\.contact_distance_mm: squeeze window"):
        run_closed_loop(_params("grasp_mrac", bottle=bottle), rig_cfg, seed=0)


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
            {"mrac": {"gamma": [1.0, 1.0, 1.0], "a_mm": 1}},
            "controller.params.mrac.a_mm: unknown key",
        ),
        ({"mrac": None}, "controller.params.mrac: missing"),
        (
            {"reference": {"a_m": 1.0, "b_m": 0.0}},
            "controller.params.reference.a_m: must be < 0",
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
    cfg = copy.deepcopy(rig_cfg)
    cfg.gripper = None
    with pytest.raises(ConfigError, match=r"rig\.gripper"):
        run_closed_loop(_params("grasp_table3"), cfg, seed=0)


def test_the_bottle_refuses_a_hardware_rig_it_has_no_driver_for() -> None:
    hw = load_rig_config("hardware")
    with pytest.raises(ConfigError, match="twin only"):
        run_closed_loop(_params("grasp_mrac"), hw, seed=0)
    # The Table 3 simulation needs no device and runs whatever the rig.
    assert run_closed_loop(_params("grasp_table3"), hw, seed=0).stopped_reason is None


# --------------------------------------------------------------------------------------------
# The phase classifier in the slip controllers (intensity alone)


def test_the_classifier_sees_the_bottle_creep_and_the_final_slip(
    bottle_runs: dict[str, ControlRun],
) -> None:
    none, slip, mrac = (bottle_runs[c].traces["phase"] for c in ("none", "slip", "mrac"))
    run = bottle_runs["none"]
    # Without control: pre-slip through the pour (the thesis's slow decrease), then a slip it
    # reports before the bottle is gone.
    assert np.mean(none == 1) > 0.5
    first_slip = run.t_s[np.flatnonzero(none == 2)[0]]
    assert run.metrics["drop_time_s"] - 0.5 < first_slip < run.metrics["drop_time_s"]
    # The controllers hold the signal steadier; MRAC most (the thesis: MRAC is the more robust).
    assert np.mean(mrac == 1) < np.mean(slip == 1) < np.mean(none == 1)
    assert not np.any(slip == 2) and not np.any(mrac == 2)


def test_a_reported_slip_closes_the_jaws_and_saves_the_bottle(rig_cfg: RigConfig) -> None:
    # Compensation off (gain 0): only the classifier's slip alarm acts. Without it the bottle
    # drops as with no control; with it, the jaws close 0.2 mm at the next 6 Hz step and hold.
    # A grip of 1.5 N (0.5 mm past contact), whose breakaway the 1 s slope window sees in time;
    # one alarm arriving after the bottle has gained speed (the shipped 1.635 N grip breaks
    # away at ~19.6 s, seen at 19.7 s) no longer saves it.
    off = _params("grasp_slip", slip_alarm_close_mm=0.0)
    off["slip"] = {**off["slip"], "gain": 0.0}
    off["bottle"] = {**off["bottle"], "initial_distance_mm": 69.5}
    on = {**off, "slip_alarm_close_mm": 0.2}
    dropped = run_closed_loop(off, rig_cfg, seed=0).metrics
    held = run_closed_loop(on, rig_cfg, seed=0)
    assert dropped["dropped"] == 1.0 and dropped["slip_alarms_n"] >= 1.0
    assert held.metrics["dropped"] == 0.0 and held.metrics["slip_alarms_n"] >= 1.0
    assert held.traces["distance_command_mm"][-1] == pytest.approx(69.5 - 0.2)


def test_compensation_waits_for_the_classifier_on_a_still_bottle(rig_cfg: RigConfig) -> None:
    # No pebbles: the pad only sees noise. Gated by the classifier (stick throughout) the jaws
    # never move; ungated, noise past a small deadband ratchets them shut.
    base = _params("grasp_slip", duration_s=20.0)
    base["bottle"] = {**base["bottle"], "pour_start_s": 100.0}
    base["slip"] = {**base["slip"], "deadband": 0.002}
    gated = run_closed_loop(base, rig_cfg, seed=0)
    ungated_params = {**base, "slip": {**base["slip"], "gate_on_phase": False}}
    ungated = run_closed_loop(ungated_params, rig_cfg, seed=0)
    assert np.all(gated.traces["phase"] == 0)
    start = base["bottle"]["initial_distance_mm"]
    assert np.all(gated.traces["distance_command_mm"] == start)
    assert ungated.traces["distance_command_mm"][-1] < start - 0.02


def test_fig8_figures_read_the_averaged_intensity_in_volts(
    rig_cfg: RigConfig, bottle_runs: dict[str, ControlRun]
) -> None:
    from rig.controllers.grasp.tactile import TactileTiltLine

    tac = rig_cfg.tactile
    assert tac is not None
    assert tac.volts_per_ratio == pytest.approx(5.0 / 1.3)
    run = bottle_runs["slip"]
    fb = run.traces["feedback_ratio"]
    # One averaged reading per 6 Hz control step over the 25 s run.
    assert np.isfinite(fb).sum() == pytest.approx(25.0 * 6.0, abs=2)
    m = run.metrics
    # The pad's deflection alone (300 g -> 500 g on the bristles, at the initial grip) darkens
    # it by this much; the grip the compensation adds darkens it further.
    cal = TactileTiltLine(tac)
    grip_n = 3.0 * (70.0 - 69.455)
    z_mm = [w * 9.81 / 6000.0 * 1e3 for w in (0.3, 0.5)]
    drop_v = (cal.ratio(grip_n, z_mm[0]) - cal.ratio(grip_n, z_mm[1])) * tac.volts_per_ratio
    assert m["feedback_level_range_v"] > drop_v > 0.1
    # Successive readings differ far less than the level moves (a slow fill at 6 Hz).
    assert 0.0 < m["feedback_step_error_max_v"] < 0.05 < m["feedback_level_range_v"]
