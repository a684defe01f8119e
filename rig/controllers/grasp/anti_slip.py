"""Anti-slip grasping (thesis ch. II): MRAC, slip compensation or no control, closed loop.

``run_closed_loop(params, rig_cfg, seed, make_world=...)`` runs one of two scenarios with one of
three controllers, chosen by ``params`` (``configs/controller/grasp_*.yaml``): ``table3``, the
thesis's simulation of the reduced plant (:func:`rig.grasp_model.reduced_plant`), or ``bottle``,
the bottle experiment on the plant the caller's ``make_world`` builds (the twin's bottle world).
The controller commands the jaw distance and sees the pad's intensity and the jaws' measured
distance, never a force. Scenarios, signs, scoring and safety: docs/controllers.md, "Anti-slip
grasping and the tactile pad".
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from rig.config import ConfigError, GripperConfig, RigConfig
from rig.controllers.grasp.mrac import MRAC, ReferenceModel
from rig.controllers.grasp.params import (
    CONTROLLERS,
    SCENARIOS,
    BottleScenario,
    GraspParams,
    mrac_gains,
    parse_params,
)
from rig.controllers.grasp.stickslip import PhaseClassifier
from rig.controllers.grasp.table3 import run_table3
from rig.controllers.grasp.tactile import TactileTiltLine
from rig.controllers.safety import CommandLimits, ControlRun, InputWatchdog
from rig.grasp_model import SLIP, STICK
from rig.gripper import GripperError

#: The thesis's band for the slip rate after the first impact (ch. II 4.2, Fig. 17), mm/s.
SLIP_RATE_BAND_MM_S = 0.2

__all__ = [
    "CONTROLLERS",
    "SCENARIOS",
    "GraspParams",
    "bottle_metrics",
    "parse_params",
    "run_closed_loop",
    "squeeze_window_mm",
]

#: Called with the physics step index and time of every control step (the runner's progress).
StepHook = Callable[[int, float], None]


class GraspWorld(Protocol):
    """The bottle scenario's plant as the loop drives it: jaws, pad and (for scoring) contact.

    ``gripper`` is a :class:`rig.gripper.Gripper` with ``distance_mm``, ``target_mm`` and the
    ``silent_after_s`` fault; ``sensor`` gives ``sample() -> (t_s, I/I0)`` with the
    ``stale_after_s`` / ``fault_after_s`` / ``fault_kind`` faults; ``contact`` is the object's
    true slip (``slip_m``, ``v_m_s``, ``z_m``, ``utilisation(grip_n)``), read only to score.
    """

    gripper: Any
    sensor: Any
    contact: Any
    mass_kg: float
    dropped: bool

    @property
    def grip_n(self) -> float: ...

    def step(self, dt_s: float) -> None: ...


#: ``make_world(scenario, rig_cfg, seed)``: the bottle scenario's plant, its noise seeded.
WorldFactory = Callable[[BottleScenario, RigConfig, int], GraspWorld]


def run_closed_loop(
    params: dict[str, Any],
    rig_cfg: RigConfig,
    seed: int,
    *,
    make_world: WorldFactory | None = None,
    on_step: StepHook | None = None,
) -> ControlRun:
    """Run one grasping controller closed loop.

    Parameters
    ----------
    params
        The ``params:`` mapping of ``configs/controller/grasp_*.yaml`` (see :class:`GraspParams`).
    rig_cfg
        The rig; the scenarios read ``rig_cfg.gripper`` (table3: its ``table3`` block) and the
        bottle ``rig_cfg.tactile`` too.
    seed
        Seeds the sensor noise (through ``make_world``).
    make_world
        Builds the bottle scenario's plant from ``params.bottle`` (the twin's:
        ``BottleWorld.for_rig``); the ``table3`` scenario needs none.
    on_step
        Called as ``on_step(step, t_s)`` at every control step (the runner's progress bar,
        or a test raising ``KeyboardInterrupt``).

    Returns
    -------
    ControlRun
        Traces over ``t_s``, the figures in ``metrics`` (``tracking_rmse_mm``, ``slip_mm``,
        ``drop_time_s`` among them), and ``stopped_reason`` if the watchdog, the gripper, a
        Ctrl-C or a dropped object ended the run early.
    """
    p = check_params(params, rig_cfg)
    assert rig_cfg.gripper is not None
    if p.scenario == "table3":
        return run_table3(p, rig_cfg.gripper.table3, on_step)
    if make_world is None:
        raise ConfigError(
            "controller.params.scenario: 'bottle' runs on a plant its caller builds; "
            "none was given (make_world)"
        )
    assert p.bottle is not None
    return _run_bottle(p, rig_cfg, seed, make_world(p.bottle, rig_cfg, seed), on_step)


def check_params(params: dict[str, Any], rig_cfg: RigConfig) -> GraspParams:
    """Typed params, checked against the rig: its gripper and pad, the squeeze window."""
    p = parse_params(params)
    if rig_cfg.gripper is None:
        raise ConfigError("rig.gripper: missing from the rig config (configs/rig/common.yaml)")
    if p.scenario == "table3":
        return p
    if rig_cfg.kind != "twin":
        # The loop drives the twin's jaws and pad; on hardware the 2F-85 driver
        # (rig.hardware.robotiq) is there, the tactile board's stream is not wired in yet.
        raise ConfigError(
            f"rig.kind: the bottle scenario runs on the twin only, got "
            f"{rig_cfg.kind!r}; the {rig_cfg.gripper.model} driver is rig.hardware.robotiq"
        )
    if rig_cfg.tactile is None:
        raise ConfigError("rig.tactile: missing from the rig config (configs/rig/common.yaml)")
    assert p.bottle is not None
    lo, hi = squeeze_window_mm(p.bottle, rig_cfg.gripper)
    if not lo <= p.bottle.initial_distance_mm <= hi:
        raise ConfigError(
            f"controller.params.bottle.initial_distance_mm: {p.bottle.initial_distance_mm:g} mm "
            f"is outside the squeeze window [{lo:.2f}, {hi:.2f}] mm (rig.gripper.force_limits_n "
            "through pad_normal_stiffness_n_per_mm)"
        )
    return p


def squeeze_window_mm(sc: BottleScenario, grip: GripperConfig) -> tuple[float, float]:
    """Jaw distances the controllers are clamped to: the force limits through the stiffness.

    Raises :class:`ConfigError` when the window leaves the gripper's stroke.
    """
    k = grip.pad_normal_stiffness_n_per_mm
    lo = sc.contact_distance_mm - grip.force_limits_n[1] / k
    hi = sc.contact_distance_mm - grip.force_limits_n[0] / k
    s_lo, s_hi = grip.stroke_mm
    if lo < s_lo or hi > s_hi:
        raise ConfigError(
            f"controller.params.bottle.contact_distance_mm: squeeze window [{lo:.2f}, {hi:.2f}] "
            f"mm is beyond rig.gripper.stroke_mm {grip.stroke_mm} of the {grip.model}"
        )
    return lo, hi


def _run_bottle(
    p: GraspParams, rig_cfg: RigConfig, seed: int, world: GraspWorld, on_step: StepHook | None
) -> ControlRun:
    tac, grip = rig_cfg.tactile, rig_cfg.gripper
    assert tac is not None and grip is not None
    sc = p.bottle
    assert sc is not None
    limits = CommandLimits(*squeeze_window_mm(sc, grip))
    cal = TactileTiltLine(tac)
    dog = InputWatchdog(p.watchdog.timeout_s, p.watchdog.max_invalid)
    if p.fault.kind == "stale":
        world.sensor.stale_after_s = p.fault.at_s
    elif p.fault.kind in ("invalid", "dark", "saturated"):
        world.sensor.fault_after_s = p.fault.at_s
        world.sensor.fault_kind = p.fault.kind
    elif p.fault.kind == "gripper_silent":
        world.gripper.silent_after_s = p.fault.at_s

    dt = p.dt_s
    n = round(p.duration_s / dt) + 1
    period = 1.0 / (p.control_hz or grip.control_hz)
    k_pad = grip.pad_normal_stiffness_n_per_mm
    names = (
        "slip_mm",
        "slip_rate_mm_s",
        "pad_deformation_mm",
        "sensor_deformation_mm",
        "sensor_slip_mm",
        "sensor_slip_rate_mm_s",
        "reference_slip_mm",
        "reference_true_slip_mm",
        "intensity_ratio",
        "feedback_ratio",
        "phase",
        "distance_mm",
        "distance_command_mm",
        "grip_force_n",
        "mass_kg",
        "friction_utilisation",
    )
    tr = {k: np.full(n, np.nan) for k in names}
    t_arr = np.arange(n) * dt

    command, _ = limits.clamp(sc.initial_distance_mm)
    n_clamped = 0
    clamped = False
    last_sample_t = -math.inf
    acc_sum, acc_n = 0.0, 0
    z0: float | None = None
    d_grasp = math.nan
    z_prev = math.nan
    z_comp = math.nan
    z_now = math.nan
    sensor_rate = math.nan
    ctl: MRAC | None = None
    ref: ReferenceModel | None = None
    x_ref = math.nan
    score_ref = ReferenceModel(p.reference.a_m, p.reference.b_m, world.contact.slip_m * 1e3)
    x_ref_true = score_ref.x_m
    next_control = 0.0
    stopped: str | None = None
    # The phase classifier on every board sample (intensity alone).
    phases = PhaseClassifier(tac, window_s=p.classifier_window_s)
    last_phase = STICK
    slip_alarms = alarms_used = 0
    moving = False  # pre-slip or slip seen since the last control step
    k_end = n
    try:
        for k in range(n):
            t = k * dt
            if k > 0:
                world.step(dt)
                if world.dropped:
                    stopped = (
                        f"object dropped at t={t:.2f} s: slipped "
                        f"{world.contact.slip_m * 1e3:.1f} mm > pad length {tac.pad_length_mm} mm"
                    )
            # The host reads every new board sample: feeds the watchdog, accumulates for the
            # control step's average (the thesis's moving average).
            ts, ratio = world.sensor.sample()
            if ts > last_sample_t:
                last_sample_t = ts
                bad = cal.sample_problem(ratio)
                dog.feed(ts, bad is None, bad or "")
                if bad is None:
                    acc_sum += ratio
                    acc_n += 1
                    phase = phases.update(ratio)
                    if phase == SLIP and last_phase != SLIP:
                        slip_alarms += 1
                    moving = moving or phase != STICK
                    last_phase = phase
            if t + 1e-12 >= next_control and stopped is None:
                next_control += period
                if on_step is not None:
                    on_step(k, t)
                # Scoring only: the object's true slip against the reference model.
                score_ref.observe(world.contact.slip_m * 1e3)
                x_ref_true = score_ref.advance(period)
                stopped, pos = _control_step_problem(dog, world, t)
                if stopped is None and acc_n:
                    if z0 is None:
                        d_grasp = pos
                    # The normal force's share, predicted from how far the jaws closed since
                    # the grasp (the loop reads no force).
                    # What the thesis's Fig. 8 plots: the averaged intensity of each step.
                    tr["feedback_ratio"][k] = acc_sum / acc_n
                    avg = cal.reading(acc_sum / acc_n, k_pad * (d_grasp - pos))
                    acc_sum, acc_n = 0.0, 0
                    if not avg.valid:
                        # Valid samples but an invalid mean: hold the command this period and
                        # let the watchdog count it.
                        dog.feed(t, False, avg.reason)
                    else:
                        z_now = avg.deformation_mm
                        if z0 is None:
                            z0 = z_prev = z_comp = z_now
                            if p.controller == "mrac":
                                assert p.mrac is not None
                                ctl = MRAC(mrac_gains(p.mrac, p.reference, command), x0=0.0)
                                ref = ctl.ref
                            else:
                                ref = ReferenceModel(p.reference.a_m, p.reference.b_m, 0.0)
                        raw = command
                        x = z_now - z0
                        # A slip the classifier saw since the last step: close the jaws now
                        # (MRAC keeps it in Theta_hat, so the next step does not undo it).
                        close = p.slip_alarm_close_mm if slip_alarms > alarms_used else 0.0
                        alarms_used = slip_alarms
                        if p.controller == "none":
                            close = 0.0
                        if ctl is not None:
                            ctl.theta -= close
                            raw = ctl.step(x, period, adapt=not clamped)
                            x_ref = ctl.x_m
                        else:
                            assert ref is not None
                            ref.observe(x)
                            x_ref = ref.advance(period)
                            # Growth since the last compensation (or the lowest reading since),
                            # so slow slip below the deadband per step still adds up.
                            z_comp = min(z_comp, z_now)
                            dz = z_now - z_comp
                            gate = moving or p.slip is None or not p.slip.gate_on_phase
                            if (
                                p.slip is not None
                                and p.controller == "slip"
                                and dz > p.slip.deadband
                                and gate
                            ):
                                raw = command - p.slip.gain * dz
                                z_comp = z_now
                            raw -= close
                        moving = False
                        # What the thesis plotted (Fig. 17): the sensed slip's rate, step to step.
                        sensor_rate = (z_now - z_prev) / period
                        z_prev = z_now
                        new, clamped = limits.clamp(raw)
                        n_clamped += clamped
                        try:
                            world.gripper.move(new)
                            command = new
                        except GripperError as exc:
                            stopped = f"gripper: {exc}; jaws left at {pos:.2f} mm"
            tr["slip_mm"][k] = world.contact.slip_m * 1e3
            tr["slip_rate_mm_s"][k] = world.contact.v_m_s * 1e3
            tr["pad_deformation_mm"][k] = world.contact.z_m * 1e3
            tr["sensor_deformation_mm"][k] = z_now
            tr["sensor_slip_mm"][k] = z_now - z0 if z0 is not None else math.nan
            tr["sensor_slip_rate_mm_s"][k] = sensor_rate
            tr["phase"][k] = last_phase
            tr["reference_slip_mm"][k] = x_ref
            tr["reference_true_slip_mm"][k] = x_ref_true
            tr["intensity_ratio"][k] = ratio
            tr["distance_mm"][k] = world.gripper.distance_mm
            tr["distance_command_mm"][k] = command
            tr["grip_force_n"][k] = world.grip_n
            tr["mass_kg"][k] = world.mass_kg
            tr["friction_utilisation"][k] = world.contact.utilisation(world.grip_n)
            if stopped is not None:
                k_end = k + 1
                break
    except KeyboardInterrupt:
        stopped = "interrupted"
        k_end = k
    t_arr = t_arr[:k_end]
    tr = {name: v[:k_end] for name, v in tr.items()}
    metrics = bottle_metrics(t_arr, tr, sc, world, n_clamped, tac.volts_per_ratio)
    reference = {
        "distance_mm": "distance_command_mm",
        "sensor_slip_mm": "reference_slip_mm",
        "slip_mm": "reference_true_slip_mm",
    }
    extra: dict[str, Any] = {"controller": p.controller, "scenario": "bottle", "seed": seed}
    if ctl is not None:
        extra["mrac_final"] = {"k_x": ctl.k_x, "k_i": ctl.k_i, "theta": ctl.theta}
    return ControlRun(
        name=f"grasp_{p.controller}_bottle",
        t_s=t_arr,
        traces=tr,
        metrics=metrics,
        stopped_reason=stopped,
        reference=reference,
        extra=extra,
    )


def _control_step_problem(
    dog: InputWatchdog, world: GraspWorld, t_s: float
) -> tuple[str | None, float]:
    """``(why the loop must stop now or None, the jaws' measured distance)``; jaws stay put."""
    reason = dog.check(t_s)
    try:
        pos = world.gripper.position_mm()
    except GripperError as exc:
        target = world.gripper.target_mm
        return f"gripper: {exc}; jaws left at their last target {target:.2f} mm", math.nan
    if reason is not None:
        return f"watchdog: {reason}; jaws held at {pos:.2f} mm", pos
    return None, pos


def bottle_metrics(
    t_s: np.ndarray,
    tr: dict[str, np.ndarray],
    sc: BottleScenario,
    world: GraspWorld,
    n_clamped: int,
    volts_per_ratio: float,
) -> dict[str, float]:
    """The bottle run's figures: tracking, slip, drop, slip rate after the first impact, grip,
    and Fig. 8's two (the averaged intensity's range and its largest step-to-step change, V)."""
    after = t_s >= sc.impact_end_s + sc.impact_settle_s
    fb = tr["feedback_ratio"][after]
    fb_v = fb[np.isfinite(fb)] * volts_per_ratio
    rate = np.abs(tr["slip_rate_mm_s"])
    sensed = np.abs(tr["sensor_slip_rate_mm_s"][after])

    def _rmse(a: np.ndarray, b: np.ndarray) -> float:
        e = a - b
        e = e[np.isfinite(e)]
        return float(np.sqrt(np.mean(e**2))) if e.size else math.nan

    out = {
        # The object's true slip against the reference model it drives (scoring only).
        "tracking_rmse_mm": _rmse(tr["slip_mm"], tr["reference_true_slip_mm"]),
        # What the pad reports against the controller's (or a bystander's) reference.
        "sensor_tracking_rmse_mm": _rmse(tr["sensor_slip_mm"], tr["reference_slip_mm"]),
        "slip_mm": float(np.max(tr["slip_mm"])) if rate.size else math.nan,
        "dropped": float(world.dropped),
        "drop_time_s": float(t_s[-1]) if world.dropped else math.nan,
        "max_abs_sensor_slip_rate_after_impact_mm_s": float(np.nanmax(sensed))
        if np.isfinite(sensed).any()
        else math.nan,
        "max_abs_slip_rate_after_impact_mm_s": float(rate[after].max())
        if after.any()
        else math.nan,
        "max_abs_slip_rate_mm_s": float(rate.max()) if rate.size else math.nan,
        "max_grip_force_n": float(np.nanmax(tr["grip_force_n"])) if rate.size else math.nan,
        "final_grip_force_n": float(tr["grip_force_n"][-1]) if rate.size else math.nan,
        "final_distance_mm": float(tr["distance_mm"][-1]) if rate.size else math.nan,
        "final_mass_kg": float(tr["mass_kg"][-1]) if rate.size else math.nan,
        "max_friction_utilisation": float(np.nanmax(tr["friction_utilisation"][after]))
        if after.any()
        else math.nan,
        "clamped_commands": float(n_clamped),
        "slip_alarms_n": float(np.sum((tr["phase"][1:] == SLIP) & (tr["phase"][:-1] != SLIP))),
        # Fig. 8a: the level the feedback keeps (max - min after the first impact) and the
        # error the compensation acts on (successive control steps' difference), V.
        "feedback_level_range_v": float(np.ptp(fb_v)) if fb_v.size else math.nan,
        "feedback_step_error_max_v": float(np.max(np.abs(np.diff(fb_v))))
        if fb_v.size > 1
        else math.nan,
        # The share of time after the first impact with the true slip rate inside the thesis's
        # +-0.2 mm/s (Fig. 17), 0-1.
        "slip_rate_in_band_share": float(np.mean(rate[after] <= SLIP_RATE_BAND_MM_S))
        if after.any()
        else math.nan,
    }
    return out
