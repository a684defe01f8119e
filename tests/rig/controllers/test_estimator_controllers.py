"""Posture and contact-force controllers closed-loop on the twin, fed by real exported estimators.

The estimators are trained (briefly) on a calibration run of the twin session they then control,
recorded without the camera, and exported with the real export stage.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from pipeline.config import compose, validate_config
from rig.controllers.feedback import contact_force, posture
from rig.twin import make_twin_rig
from tests.helpers.controller_models import export_estimators, record_twin_rows

pytestmark = pytest.mark.slow
CONFIGS = Path(__file__).resolve().parents[3] / "configs" / "controller"
CONTROL_SEED = 21


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict[str, Path]:
    # Calibrated on the session it controls, as on the rig after re-tensioning: sessions of the
    # calibrated twin differ as the thesis's did (5.69 deg for an estimator from other sessions).
    root = tmp_path_factory.mktemp("ctl-models")
    data = record_twin_rows("mixed", seed=CONTROL_SEED)
    total = {"features": ["flexor_mm", "extensor_mm", "intensity_ratio", "direction",
                          "flexor_load", "extensor_load"]}  # fmt: skip
    angles = export_estimators(root / "angle", data, {"theta_total_deg": total})
    # Force: presses on the hard surface at the thesis's postures, approached from rest as the
    # force controller approaches its posture (the sheath friction remembers the way there).
    press = record_twin_rows(
        "press",
        seed=CONTROL_SEED,
        overrides=("protocol.phases.1.surfaces=[hard]", "protocol.phases.1.frequencies_hz=[0.2]"),
    )
    force = {"where": {"surface": "hard"}}
    return {**angles, **export_estimators(root / "force", press, {"force_n": force})}


@pytest.fixture(scope="module")
def rig_cfg():
    return validate_config(compose([])).rig


def _params(name: str, **over) -> dict:
    params = OmegaConf.to_container(OmegaConf.load(CONFIGS / f"{name}.yaml").params)
    params.update(over)
    return params


def test_posture_loop_removes_a_feedforward_error_using_only_the_estimate(models, rig_cfg):
    # Setpoints up to 70 deg: open loop overshoots by the 8 deg bias and must stay inside the
    # estimator's training range (beyond it the watchdog would stop the run, as it should).
    common = {
        "model": str(models["theta_total_deg"]),
        "feedforward_bias_deg": 8.0,
        "setpoints_deg": [30.0, 60.0, 70.0, 45.0],
    }
    closed = posture.run_closed_loop(
        _params("posture", **common), rig_cfg, CONTROL_SEED, make_rig=make_twin_rig
    )
    opened = posture.run_closed_loop(
        _params("posture", **common, kp=0.0, ki=0.0), rig_cfg, CONTROL_SEED, make_rig=make_twin_rig
    )
    assert closed.stopped_reason is None and opened.stopped_reason is None
    m, o = closed.metrics, opened.metrics
    # The loop holds its feedback on the setpoint...
    # (the steps' transients are most of it, about 2 deg RMS over the four steps: on the step
    # down the motor unloads through the sheath's capstan band before the finger follows)
    assert m["estimated_tracking_rmse_deg"] < 2.5
    # ...so the true error is about the estimator's own error, far below open loop's.
    assert m["tracking_rmse_deg"] < m["estimator_rmse_deg"] + 1.5
    assert m["tracking_rmse_deg"] < 0.5 * o["tracking_rmse_deg"]
    assert o["tracking_rmse_deg"] > 5.0  # the bias really was there
    assert set(closed.reference) <= set(closed.traces)
    assert closed.extra["calibration"] == {"total": "uncalibrated"}


def test_a_posture_loop_whose_model_cannot_be_calibrated_runs_on_and_says_so(models, rig_cfg):
    # This estimator was trained without calibration routines: it records no session prior.
    run = posture.run_closed_loop(
        _params("posture", model=str(models["theta_total_deg"]), calibrate_s=6.0,
                setpoints_deg=[30.0, 45.0]),
        rig_cfg, CONTROL_SEED, make_rig=make_twin_rig,
    )  # fmt: skip
    assert run.stopped_reason is None
    assert run.extra["calibration"]["total"].startswith("uncalibrated: the model records no")


@pytest.mark.parametrize("surface", ["hard", "soft"])
def test_attenuation_targets_are_held_and_larger_targets_press_harder(rig_cfg, surface):
    # Figure 64's 10, 20 and 25 %, inside the 0-4 mm press and the thesis's 3 N. The soft
    # surface's shallower pinch (Fig. 59) loses about 22 % at the full press: there the 25 %
    # target drives the stage to the end of its travel and stops short of it.
    run = contact_force.run_closed_loop(
        _params("attenuation", surface=surface), rig_cfg, CONTROL_SEED, make_rig=make_twin_rig
    )
    assert run.stopped_reason is None
    m = run.metrics
    depth = run.traces["stage_depth_mm"]
    lo, hi = rig_cfg.stage.travel_mm
    for i, target in enumerate((0.10, 0.20, 0.25)):
        if surface == "soft" and target == 0.25:
            assert 0.19 < m[f"attenuation_{i}"] < target - 0.01, (i, m)
            assert depth.max() == pytest.approx(hi, abs=0.05)
        else:
            assert abs(m[f"attenuation_{i}"] - target) < 0.01, (i, m)
    forces = [m[f"true_force_n_{i}"] for i in range(3)]
    assert forces[0] > 0.5 and np.all(np.diff(forces) > 0.2), forces  # the thesis's Fig. 64-65
    assert forces[-1] <= 3.0, forces
    assert depth.min() >= lo and depth.max() <= hi


def test_force_loop_holds_the_estimated_force_near_the_true_one(models, rig_cfg):
    params = _params("force", model=str(models["force_n"]))
    run = contact_force.run_closed_loop(params, rig_cfg, CONTROL_SEED, make_rig=make_twin_rig)
    assert run.stopped_reason is None
    m = run.metrics
    for i, target in enumerate((1.0, 2.0, 2.5)):
        assert abs(m[f"estimated_force_n_{i}"] - target) < 0.1, (i, m)
        # On an unseen session the estimate's slope is off by up to ~20 %: the true force
        # lands within 0.7 N of the target (``make control ARGS=controller=force`` reports it).
        assert abs(m[f"true_force_n_{i}"] - target) < 0.7, (i, m)


def test_watchdog_stops_the_loop_when_feedback_goes_invalid(models, rig_cfg):
    # Far outside the model's training range: the estimate is flagged invalid and the loop stops.
    params = _params("posture", model=str(models["theta_total_deg"]), setpoints_deg=[30.0])
    params["hold_s"], params["settle_s"] = 2.0, 1.0
    run = posture.run_closed_loop(
        {**params, "feedforward_bias_deg": 200.0}, rig_cfg, 5, make_rig=make_twin_rig
    )
    assert run.stopped_reason is not None and "watchdog" in run.stopped_reason
    assert "out of training range" in run.stopped_reason


def test_a_command_capped_at_the_fingers_range_is_counted(models, rig_cfg):
    # The setpoint at the top of the total range and a feed-forward 20 deg short: the integral
    # asks for more than 120 deg, which the loop caps at the range and counts.
    params = _params(
        "posture", model=str(models["theta_total_deg"]), setpoints_deg=[120.0], hold_s=3.0,
        settle_s=1.0, feedforward_bias_deg=-20.0, ki=5.0,
    )  # fmt: skip
    run = posture.run_closed_loop(params, rig_cfg, CONTROL_SEED, make_rig=make_twin_rig)
    # The first tick asks for exactly 120 deg (no integral yet); from then on every tick is
    # capped (anti-windup holds the integral while it is), and each one is counted.
    capped = run.traces["commanded_total_deg"][1:] >= 120.0
    assert capped.sum() > 100
    assert run.metrics["clamped_commands"] == capped.sum()


def test_watchdog_stops_the_loop_when_the_photodiode_goes_silent(models, rig_cfg):
    # The board's serial line goes quiet mid-hold (cable pulled): the motors still answer, so
    # the estimate would go on from a frozen intensity; the loop must stop on the stale input.
    from rig.controllers.feedback.loop import EstimatorLoop
    from rig.estimator import LiveEstimator

    est = LiveEstimator.load(str(models["theta_total_deg"]))
    seeded = dataclasses.replace(rig_cfg, seed=CONTROL_SEED)
    loop = EstimatorLoop(seeded, {"total": est}, rig=make_twin_rig(seeded))
    try:
        loop.start(1.0)
        loop.arm_watchdog()
        t_silent, tripped = None, None
        while (t := loop.tick()) < 3.0:
            loop.command_total(40.0)
            loop.feedback(t)
            if (reason := loop.watchdog.check(t)) is not None:
                tripped = (t, reason)
                break
            if t_silent is None and t >= 2.0:
                loop.rig.board.stop()
                t_silent = t
        assert t_silent is not None and tripped is not None, "the watchdog never tripped"
        t_trip, reason = tripped
        # The estimator itself refuses the frozen intensity first (its input age limit).
        assert reason.startswith("total: stale input"), reason
        # Tripped within the stale timeout plus a control tick or two of the silence.
        assert t_silent < t_trip <= t_silent + loop.stale_after_s + 2.5 / loop.rate_hz
    finally:
        loop.stop()


def test_each_controller_refuses_a_model_of_another_target(models, rig_cfg):
    from rig.estimator.artifact import ArtifactError

    wrong = _params("posture", model=str(models["force_n"]))
    with pytest.raises(ArtifactError, match=r"a model of 'force_n', but 'theta_total_deg'"):
        posture.run_closed_loop(wrong, rig_cfg, CONTROL_SEED, make_rig=make_twin_rig)
    wrong = _params("force", model=str(models["theta_total_deg"]))
    with pytest.raises(ArtifactError, match=r"a model of 'theta_total_deg', but 'force_n'"):
        contact_force.run_closed_loop(wrong, rig_cfg, CONTROL_SEED, make_rig=make_twin_rig)
