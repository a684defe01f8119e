"""Anti-slip grasping (seed ch. II): MRAC, slip compensation or no control, closed loop.

Numpy only. ``run_closed_loop(params, rig_cfg, seed)`` runs one of two scenarios with one of
three controllers, chosen by ``params`` (the ``params:`` mapping of
``configs/controller/grasp_*.yaml``):

- ``scenario: table3`` -- the seed's simulation (Table 3, Fig. 13): the reduced plant of eqs.
  3-6 (:func:`rig.controllers.lugre.reduced_plant`) starting from ``x(0) = 1 mm`` of slip,
  measured exactly; ``x`` in m, ``u`` the grip displacement ``y`` in m.
- ``scenario: bottle`` -- the bottle experiment on the twin (:mod:`rig.controllers.grasp_twin`):
  a bottle between two LuGre pads, pebbles poured in up to 500 g; the controller sees only the
  tactile pad's intensity (through :class:`rig.controllers.tactile.TactileCalibration`) and the
  gripper's force reading, and commands the jaws' normal force at ``rig.gripper.control_hz``.

Controllers: ``mrac`` (:mod:`rig.controllers.mrac`; on the bottle its state is the pad's slip
deformation since the grasp, in mm, and its input the normal force in N), ``slip`` (the seed's
compensation: when the deformation grows between two readings the grip is squeezed by as much,
``F += gain * k_pad * dz``) and ``none`` (the initial grip held).

Safety: every command goes through :class:`rig.controllers.safety.CommandLimits` (the
gripper's force limits; MRAC adaptation pauses while clamped); the tactile stream feeds an
:class:`rig.controllers.safety.InputWatchdog`, and when it trips (stale or invalid samples) the
loop stops with the gripper **holding its last safe command** -- opening would drop the object;
Ctrl-C (``KeyboardInterrupt``) ends the loop the same way with ``stopped_reason="interrupted"``.
Either way the partial :class:`rig.controllers.safety.ControlRun` is returned.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from rig.config import ConfigError, RigConfig
from rig.controllers.grasp_params import (
    CONTROLLERS,
    SCENARIOS,
    BottleScenario,
    GraspParams,
    mrac_gains,
    parse_params,
)
from rig.controllers.grasp_table3 import run_table3
from rig.controllers.grasp_twin import BottleWorld
from rig.controllers.mrac import MRAC
from rig.controllers.safety import CommandLimits, ControlRun, InputWatchdog
from rig.controllers.tactile import TactileCalibration

__all__ = [
    "CONTROLLERS",
    "SCENARIOS",
    "GraspParams",
    "bottle_metrics",
    "parse_params",
    "run_closed_loop",
]

#: Called with the physics step index and time of every control step (the runner's progress).
StepHook = Callable[[int, float], None]


def run_closed_loop(
    params: dict[str, Any],
    rig_cfg: RigConfig,
    seed: int,
    *,
    on_step: StepHook | None = None,
) -> ControlRun:
    """Run one grasping controller closed loop on the twin.

    Parameters
    ----------
    params
        The ``params:`` mapping of ``configs/controller/grasp_*.yaml`` (see :class:`GraspParams`).
    rig_cfg
        The rig; the bottle scenario reads ``rig_cfg.tactile`` and ``rig_cfg.gripper``.
    seed
        Seeds the sensor and force-reading noise.
    on_step
        Called as ``on_step(step, t_s)`` at every control step (the runner's progress bar,
        or a test raising ``KeyboardInterrupt``).

    Returns
    -------
    ControlRun
        Traces over ``t_s``, the figures in ``metrics``, and ``stopped_reason`` if the
        watchdog, a Ctrl-C or a dropped object ended the run early.
    """
    p = parse_params(params)
    if p.scenario == "table3":
        return run_table3(p, on_step)
    if rig_cfg.kind != "sim":
        # No gripper driver exists yet: never let a hardware config believe it is in control.
        model = rig_cfg.gripper.model if rig_cfg.gripper else "gripper"
        raise ConfigError(
            f"rig.kind: the bottle scenario runs on the twin only (rig=sim), got "
            f"{rig_cfg.kind!r}; there is no driver for the {model} yet"
        )
    if rig_cfg.tactile is None or rig_cfg.gripper is None:
        raise ConfigError(
            "rig.tactile / rig.gripper: missing from the rig config (configs/rig/common.yaml)"
        )
    return _run_bottle(p, rig_cfg, seed, on_step)


def _run_bottle(
    p: GraspParams, rig_cfg: RigConfig, seed: int, on_step: StepHook | None
) -> ControlRun:
    tac, grip = rig_cfg.tactile, rig_cfg.gripper
    assert tac is not None and grip is not None
    sc = p.bottle
    assert sc is not None
    rng = np.random.default_rng(seed)
    world = BottleWorld(sc, tac, grip, rng)
    cal = TactileCalibration(tac)
    limits = CommandLimits(*grip.force_limits_n)
    dog = InputWatchdog(p.watchdog.timeout_s, p.watchdog.max_invalid)
    if p.fault.kind == "stale":
        world.sensor.stale_after_s = p.fault.at_s
    elif p.fault.kind == "invalid":
        world.sensor.invalid_after_s = p.fault.at_s

    dt = p.dt_s
    n = round(p.duration_s / dt) + 1
    period = 1.0 / (p.control_hz or grip.control_hz)
    tau_sensor = 1.0 / (2.0 * math.pi * tac.bandwidth_hz)
    names = (
        "slip_mm",
        "slip_rate_mm_s",
        "pad_deformation_mm",
        "sensor_deformation_mm",
        "sensor_slip_mm",
        "sensor_slip_rate_mm_s",
        "reference_slip_mm",
        "intensity_ratio",
        "grip_force_n",
        "grip_command_n",
        "mass_kg",
        "friction_utilisation",
    )
    tr = {k: np.full(n, np.nan) for k in names}
    t_arr = np.arange(n) * dt

    command, _ = limits.clamp(sc.initial_grip_n)
    n_clamped = 0
    clamped = False
    force_est = world.force_reading_n()  # the reading low-passed at the pad's bandwidth
    last_sample_t = -math.inf
    acc_sum, acc_n = 0.0, 0
    z0: float | None = None
    z_prev = math.nan
    z_now = math.nan
    sensor_rate = math.nan
    ctl: MRAC | None = None
    x_ref = math.nan
    next_control = 0.0
    stopped: str | None = None
    k_end = n
    try:
        for k in range(n):
            t = k * dt
            if k > 0:
                world.step(dt, command)
                if world.dropped:
                    stopped = (
                        f"object dropped at t={t:.2f} s: slipped "
                        f"{world.contact.slip_m * 1e3:.1f} mm > pad length {tac.pad_length_mm} mm"
                    )
            # The host reads every new board sample: feeds the watchdog, accumulates for the
            # control step's average (the seed's moving average).
            ts, ratio = world.sensor.sample()
            if ts > last_sample_t:
                last_sample_t = ts
                reading = cal.reading(ratio, force_est)
                dog.feed(ts, reading.valid, reading.reason or "tactile: invalid sample")
                if reading.valid:
                    acc_sum += ratio
                    acc_n += 1
            if t + 1e-12 >= next_control and stopped is None:
                next_control += period
                if on_step is not None:
                    on_step(k, t)
                reason = dog.check(t)
                avg = None
                if reason is not None:
                    stopped = f"watchdog: {reason}; gripper holds {command:.3f} N"
                elif acc_n:
                    # Divide the normal force's share out with the force reading lagged like the
                    # pad, so a grip change is not mistaken for tilt.
                    a = 1.0 - math.exp(-period / tau_sensor)
                    force_est += a * (world.force_reading_n() - force_est)
                    avg = cal.reading(acc_sum / acc_n, force_est)
                    acc_sum, acc_n = 0.0, 0
                    if not avg.valid:
                        # Valid samples but an invalid mean (the force estimate moved): hold the
                        # command this period and let the watchdog count it.
                        dog.feed(t, False, avg.reason)
                        avg = None
                if avg is not None:
                    z_now = avg.deformation_mm
                    if z0 is None:
                        z0 = z_prev = z_now
                        if p.controller == "mrac":
                            assert p.mrac is not None
                            ctl = MRAC(mrac_gains(p.mrac, command), x0=0.0)
                    raw = command
                    if ctl is not None:
                        raw = ctl.step(z_now - z0, period, adapt=not clamped)
                        x_ref = ctl.x_m
                    elif p.slip is not None and p.controller == "slip":
                        dz = z_now - z_prev
                        if dz > p.slip.deadband:
                            raw = command + p.slip.gain * grip.pad_normal_stiffness_n_per_mm * dz
                    # What the seed plotted (Fig. 17): the sensed slip's rate, control step to step.
                    sensor_rate = (z_now - z_prev) / period
                    z_prev = z_now
                    command, clamped = limits.clamp(raw)
                    n_clamped += clamped
            tr["slip_mm"][k] = world.contact.slip_m * 1e3
            tr["slip_rate_mm_s"][k] = world.contact.v_m_s * 1e3
            tr["pad_deformation_mm"][k] = world.contact.z_m * 1e3
            tr["sensor_deformation_mm"][k] = z_now
            tr["sensor_slip_mm"][k] = z_now - z0 if z0 is not None else math.nan
            tr["sensor_slip_rate_mm_s"][k] = sensor_rate
            tr["reference_slip_mm"][k] = x_ref
            tr["intensity_ratio"][k] = ratio
            tr["grip_force_n"][k] = world.grip_n
            tr["grip_command_n"][k] = command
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
    if p.controller != "mrac":
        del tr["reference_slip_mm"]
    metrics = bottle_metrics(t_arr, tr, sc, world, n_clamped)
    reference = {"grip_force_n": "grip_command_n"}
    if "reference_slip_mm" in tr:
        reference["sensor_slip_mm"] = "reference_slip_mm"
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


def bottle_metrics(
    t_s: np.ndarray,
    tr: dict[str, np.ndarray],
    sc: BottleScenario,
    world: BottleWorld,
    n_clamped: int,
) -> dict[str, float]:
    """The bottle run's figures: slip rate after the first impact, slip, drop, grip."""
    after = t_s >= sc.impact_end_s + sc.impact_settle_s
    rate = np.abs(tr["slip_rate_mm_s"])
    sensed = np.abs(tr["sensor_slip_rate_mm_s"][after])
    out = {
        "max_abs_sensor_slip_rate_after_impact_mm_s": float(np.nanmax(sensed))
        if np.isfinite(sensed).any()
        else math.nan,
        "max_abs_slip_rate_after_impact_mm_s": float(rate[after].max())
        if after.any()
        else math.nan,
        "max_abs_slip_rate_mm_s": float(rate.max()) if rate.size else math.nan,
        "slip_mm": float(tr["slip_mm"][-1]) if rate.size else math.nan,
        "dropped": float(world.dropped),
        "drop_time_s": float(t_s[-1]) if world.dropped else math.nan,
        "max_grip_force_n": float(np.nanmax(tr["grip_force_n"])) if rate.size else math.nan,
        "final_grip_force_n": float(tr["grip_force_n"][-1]) if rate.size else math.nan,
        "final_mass_kg": float(tr["mass_kg"][-1]) if rate.size else math.nan,
        "max_friction_utilisation": float(np.nanmax(tr["friction_utilisation"][after]))
        if after.any()
        else math.nan,
        "commands_clamped_n": float(n_clamped),
    }
    return out
