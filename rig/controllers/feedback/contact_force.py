"""Contact-force control at the fingertip (thesis ch. VI 3.2): hold a light attenuation, or a force.

The finger holds a posture and the stage presses a surface into the tip: mode ``attenuation``
(the thesis's experiment, Figs. 64-65) drives the stage until the light lost since contact,
``1 - I / I_ref``, reaches each target; mode ``force`` holds a force with the live force
estimator. A P law on the stage's velocity, clamped to its travel. The params and the report:
docs/controllers.md, "Estimator-fed loops" (attenuation, force).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from rig.config import RigConfig
from rig.controllers.feedback.loop import EstimatorLoop, RigFactory
from rig.controllers.feedback.params import ContactParams, parse_contact
from rig.controllers.safety import CommandLimits, ControlRun
from rig.estimator import LiveEstimator

#: The target this controller's estimator must estimate; a model of another is refused.
TARGET = "force_n"


def check_params(params: dict[str, Any], rig_cfg: RigConfig) -> ContactParams:
    """Typed params, checked against the rig (:func:`.params.parse_contact`)."""
    return parse_contact(params, rig_cfg, EstimatorLoop.stale_after_s)


def run_closed_loop(
    params: dict, rig_cfg: RigConfig, seed: int, *, make_rig: RigFactory
) -> ControlRun:
    """Hold each target in turn; return traces and, per target, the held figures.

    Metrics per target ``i`` (over the second half of its hold): ``target_i``,
    ``attenuation_i`` (achieved), ``true_force_n_i`` (twin truth), ``estimated_force_n_i``
    (force mode), ``error_i`` (achieved minus target in the controlled quantity); and
    ``clamped_commands``, the stage commands capped at its travel.
    """
    p = check_params(params, rig_cfg)
    mode = p.mode
    rig_cfg = dataclasses.replace(rig_cfg, seed=int(seed))
    estimators = (
        {"force": LiveEstimator.load(str(p.model), expect_target=TARGET)} if mode == "force" else {}
    )
    loop = EstimatorLoop(rig_cfg, estimators, rig=make_rig(rig_cfg), rate_hz=p.rate_hz)
    depth_limits = CommandLimits(*rig_cfg.stage.travel_mm)
    targets, hold_s = list(p.targets), p.hold_s
    dt = 1.0 / p.rate_hz
    n_clamped = 0
    log: dict[str, list[float]] = {k: [] for k in ("t", "target", "att", "depth", "force_est")}
    stopped, depth, i_ref, tare_n, t_start = None, 0.0, np.nan, 0.0, 0.0
    try:
        loop.start(p.rest_s)
        # Settle at the posture and take the pre-contact intensity as the reference.
        t_settle = loop.now_s() + p.settle_s
        ref_counts: list[float] = []
        ref_force: list[float] = []
        while (t := loop.tick()) < t_settle:
            loop.command_total(p.posture_total_deg)
            fb = loop.feedback(t)
            if t > t_settle - 0.5 * p.settle_s and np.isfinite(fb.counts):
                ref_counts.append(fb.counts)
                if mode == "force" and fb.estimates["force"].valid:
                    ref_force.append(fb.estimates["force"].value)
        if not ref_counts:
            raise _NoReference("no photodiode sample during the settle before contact")
        i_ref = float(np.median(ref_counts))
        # Tare: the estimate before contact is zero force by definition (like a load cell's).
        tare_n = float(np.median(ref_force)) if ref_force and p.tare else 0.0
        loop.rig.stage.set_surface(p.surface)
        t_start = loop.now_s()
        loop.arm_watchdog()
        while (t := loop.tick()) - t_start < hold_s * len(targets):
            target = targets[min(int((t - t_start) // hold_s), len(targets) - 1)]
            loop.command_total(p.posture_total_deg)
            fb = loop.feedback(t)
            if (reason := loop.watchdog.check(t)) is not None:
                stopped = f"watchdog: {reason}"
                break
            attenuation = 1.0 - fb.counts / i_ref if np.isfinite(fb.counts) else np.nan
            force_est = fb.estimates["force"].value - tare_n if mode == "force" else np.nan
            measured = attenuation if mode == "attenuation" else force_est
            if np.isfinite(measured):
                depth, capped = depth_limits.clamp(depth + p.kp_gain * (target - measured) * dt)
                n_clamped += int(capped)
            loop.rig.stage.move_to(depth)
            for key, value in zip(
                log, (t - t_start, target, attenuation, depth, force_est), strict=True
            ):
                log[key].append(float(value))
        loop.rig.stage.move_to(depth_limits.low)
    except KeyboardInterrupt:
        stopped = "interrupted"
    except _NoReference as exc:
        stopped = str(exc)
    finally:
        loop.stop()
    t_s = np.asarray(log["t"])
    true_force = loop.truth_at(t_s + t_start, "force_n") if log["t"] else np.array([])
    traces = {
        "target": np.asarray(log["target"]),
        "attenuation": np.asarray(log["att"]),
        "stage_depth_mm": np.asarray(log["depth"]),
        "true_force_n": true_force,
        "estimated_force_n": np.asarray(log["force_est"]),
    }
    metrics: dict[str, float] = {
        "i_ref_counts": i_ref if log["t"] else np.nan,
        "clamped_commands": float(n_clamped + loop.n_clamped),
    }
    if mode == "force":
        metrics["tare_n"] = tare_n
    controlled = traces["attenuation"] if mode == "attenuation" else traces["estimated_force_n"]
    for i, target in enumerate(targets):
        held = (t_s >= (i + 0.5) * hold_s) & (t_s < (i + 1) * hold_s)
        if not held.any():
            continue
        metrics[f"target_{i}"] = target
        metrics[f"attenuation_{i}"] = float(np.nanmean(traces["attenuation"][held]))
        metrics[f"true_force_n_{i}"] = float(np.nanmean(true_force[held]))
        if mode == "force":
            metrics[f"estimated_force_n_{i}"] = float(np.nanmean(controlled[held]))
        metrics[f"error_{i}"] = float(np.nanmean(controlled[held]) - target)
    reference = {"attenuation": "target"} if mode == "attenuation" else {
        "estimated_force_n": "target", "true_force_n": "target"}  # fmt: skip
    return ControlRun(
        name=f"contact_{mode}",
        t_s=t_s,
        traces=traces,
        metrics=metrics,
        stopped_reason=stopped,
        reference=reference,
    )


class _NoReference(Exception):
    """The settle before contact gave no light to reference the attenuation to."""
