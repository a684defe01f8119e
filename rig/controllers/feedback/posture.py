"""Posture control: track a desired total flexion using only the live estimator's feedback.

Feed-forward from the tendon kinematics plus a PI loop on the *estimated* total angle; no camera,
no truth in the loop (the twin's truth only scores the run). ``feedforward_bias_deg`` adds a
deliberate feed-forward error that open loop keeps and the feedback removes. The params and the
report: docs/controllers.md, "Estimator-fed loops" (posture).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from rig.config import RigConfig
from rig.controllers.feedback.loop import EstimatorLoop, RigFactory
from rig.controllers.feedback.params import PostureParams, parse_posture
from rig.controllers.safety import CommandLimits, ControlRun
from rig.estimator import LiveEstimator

#: The target this controller's estimator must estimate; a model of another is refused.
TARGET = "theta_total_deg"


def staircase_deg(t_s: np.ndarray, setpoints_deg: list[float], hold_s: float) -> np.ndarray:
    """Desired total angle at ``t_s``: each setpoint held ``hold_s`` in turn, the last held on.

    Examples
    --------
    >>> staircase_deg(np.array([0.0, 1.5, 9.0]), [30.0, 60.0], hold_s=1.0).tolist()
    [30.0, 60.0, 60.0]
    """
    k = np.minimum((np.asarray(t_s) // hold_s).astype(int), len(setpoints_deg) - 1)
    return np.asarray(setpoints_deg, dtype=np.float64)[k]


def check_params(params: dict[str, Any], rig_cfg: RigConfig) -> PostureParams:
    """Typed params, checked against the rig (:func:`.params.parse_posture`)."""
    return parse_posture(params, rig_cfg, EstimatorLoop.stale_after_s)


def run_closed_loop(
    params: dict, rig_cfg: RigConfig, seed: int, *, make_rig: RigFactory
) -> ControlRun:
    """Track the staircase on ``rig_cfg``'s rig; return traces and error figures.

    Metrics (deg, over the held part of every step): ``tracking_rmse_deg`` and
    ``tracking_max_error_deg`` (the true total angle against the setpoint, twin only),
    ``estimated_tracking_rmse_deg`` (the estimate against the setpoint: what the loop sees),
    ``estimator_rmse_deg`` (estimate vs truth), plus ``clamped_commands``: control ticks whose
    command was capped, at the finger's total flexion range or at the tendon travel.
    """
    p = check_params(params, rig_cfg)
    bias_deg = p.feedforward_bias_deg
    rig_cfg = dataclasses.replace(rig_cfg, seed=int(seed))
    est = LiveEstimator.load(p.model, expect_target=TARGET)
    loop = EstimatorLoop(rig_cfg, {"total": est}, rig=make_rig(rig_cfg), rate_hz=p.rate_hz)
    lo, hi = rig_cfg.finger.total_angle_deg
    total_limits = CommandLimits(lo, hi)
    setpoints, hold_s = list(p.setpoints_deg), p.hold_s
    duration_s = hold_s * len(setpoints)
    dt = 1.0 / p.rate_hz
    n_total_clamped = 0
    t_log, desired, estimate, std, command = [], [], [], [], []
    integral, stopped = 0.0, None
    try:
        loop.start(p.rest_s)
        if p.calibrate_s > 0.0:
            loop.calibrate(p.calibrate_s)
        t_start = loop.now_s()
        loop.arm_watchdog()
        while (t := loop.tick()) - t_start < duration_s:
            goal = float(staircase_deg(np.array([t - t_start]), setpoints, hold_s)[0])
            fb = loop.feedback(t)
            e = fb.estimates["total"]
            if (reason := loop.watchdog.check(t)) is not None:
                stopped = f"watchdog: {reason}"
                break
            error = goal - e.value
            # Integrate only while the command is not saturated (anti-windup).
            u_ff = goal + p.kp * error + integral
            u, clamped = total_limits.clamp(u_ff)
            if not clamped:
                integral += p.ki * error * dt
            n_before = loop.n_clamped
            loop.command_total(u + bias_deg)
            # One count per capped command: the loop counts a capped tendon travel itself.
            n_total_clamped += int(clamped and loop.n_clamped == n_before)
            t_log.append(t - t_start)
            desired.append(goal)
            estimate.append(e.value)
            std.append(e.std)
            command.append(u)
    except KeyboardInterrupt:
        stopped = "interrupted"
    finally:
        loop.stop()
    t_s = np.asarray(t_log)
    truth = loop.truth_at(t_s + t_start, "theta_total_deg") if t_log else np.array([])
    d, e_arr = np.asarray(desired), np.asarray(estimate)
    held = (t_s % hold_s) >= p.settle_s
    metrics = {
        "tracking_rmse_deg": _rms(truth[held] - d[held]),
        "tracking_max_error_deg": _max_abs(truth[held] - d[held]),
        "estimated_tracking_rmse_deg": _rms(e_arr[held] - d[held]),
        "estimator_rmse_deg": _rms(e_arr - truth),
        "clamped_commands": float(loop.n_clamped + n_total_clamped),
        "duration_s": float(t_s[-1]) if t_log else 0.0,
    }
    return ControlRun(
        name="posture",
        t_s=t_s,
        traces={
            "desired_total_deg": d,
            "estimated_total_deg": e_arr,
            "true_total_deg": truth,
            "commanded_total_deg": np.asarray(command),
            "estimate_std_deg": np.asarray(std),
        },
        metrics=metrics,
        stopped_reason=stopped,
        reference={
            "true_total_deg": "desired_total_deg",
            "estimated_total_deg": "desired_total_deg",
        },
        extra={"calibration": dict(loop.calibration_status)},
    )


def _max_abs(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(np.max(np.abs(x))) if x.size else float("nan")


def _rms(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")
