"""The closed loop every chain controller shares: a torque controller against a simulated chain.

:func:`run_loop` integrates the plant (:mod:`rig.dynamics`, RK4 under a zero-order-held torque)
while the controller runs at ``control_hz`` on sampled joint feedback; every torque is clamped
to its tendon limit, an :class:`~rig.controllers.safety.InputWatchdog` stops the motors on stale
or invalid feedback (a fault can be injected from the params, so the stop path runs as on the
rig), and Ctrl-C returns what was recorded. The params, the limits and the report's shared tail
live here too. See docs/controllers.md, "Chain dynamics".
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from rig.config import ConfigError, JointRangesDeg, RigConfig, from_dict, validate
from rig.controllers.chain.tendons import TendonMap, tendon_report
from rig.controllers.safety import CommandLimits, ControlRun, InputWatchdog
from rig.dynamics import JOINT_NAMES, FingerDynamics, perturbed_plant, rk4_step

FloatArray = NDArray[np.float64]

M = TypeVar("M", bound=FingerDynamics)

#: ``controller(t_s, q_rad, qd_rad_s) -> tau_nm``: the torque the controller asks for.
Controller = Callable[[float, FloatArray, FloatArray], FloatArray]


@dataclass
class FeedbackFault:
    """A fault injected into the joint-state feedback from ``start_s`` on.

    ``stale``: no new sample arrives (a stalled encoder stream); ``invalid``: samples arrive
    but carry NaN (a broken reading).
    """

    kind: str = field(metadata={"choices": ("stale", "invalid")})
    start_s: float = field(default=0.0, metadata={"ge": 0.0, "finite": True})


@dataclass
class LoopParams:
    """Loop settings every finger controller shares (``params:`` keys of its config)."""

    #: Finite, as every time and rate here: the loop runs ``duration_s * control_hz`` steps.
    duration_s: float = field(default=2.0, metadata={"gt": 0.0, "finite": True})
    control_hz: float = field(default=500.0, metadata={"gt": 0.0, "finite": True})
    #: RK4 steps of the plant per control period.
    substeps: int = field(default=1, metadata={"ge": 1})
    #: Each plant link mass differs from the controller's model by a factor drawn uniformly in
    #: ``1 +- plant_mass_error`` (seeded): the 28 g total is measured, its split is assumed.
    plant_mass_error: float = field(default=0.0, metadata={"ge": 0.0, "le": 0.5})
    #: Longest gap between valid feedback samples before the motors are stopped.
    watchdog_timeout_s: float = field(default=0.01, metadata={"gt": 0.0, "finite": True})
    #: The chain model has no mechanical stops: a joint measured further than this past its
    #: travel limits stops the run (the model no longer describes the finger).
    range_margin_deg: float = field(default=0.5, metadata={"ge": 0.0, "finite": True})
    feedback_fault: FeedbackFault | None = None
    #: Two tendons give a step's joint torque when the closest tensions they can pull
    #: (``rig.controllers.chain.tendons``) miss it by at most this share of its size.
    tendon_tolerance_frac: float = field(default=0.05, metadata={"ge": 0.0, "le": 1.0})


@dataclass
class TrackingGains(LoopParams):
    """:class:`LoopParams` and the gains of a computed-torque law on the coordinate it tracks:
    ``kp`` per s^2, ``kv`` per s, ``ki`` per s^3 (``ki_1_s3 = 0`` is the thesis's law)."""

    kp_1_s2: float = field(default=7500.0, metadata={"gt": 0.0, "finite": True})
    kv_1_s: float = field(default=150.0, metadata={"ge": 0.0, "finite": True})
    ki_1_s3: float = field(default=0.0, metadata={"ge": 0.0, "finite": True})


def parse_params(cls: type, params: dict[str, Any], name: str) -> Any:
    """Typed, bound-checked params from a controller config's ``params:`` mapping.

    Raises
    ------
    ConfigError
        Naming ``controller.params.<key>`` (and the controller) for unknown, missing or
        out-of-bounds keys.
    """
    path = "controller.params"
    try:
        return validate(from_dict(cls, dict(params or {}), path), path)
    except ConfigError as exc:
        raise ConfigError(f"controller {name!r}: {exc}") from exc


def split_loop_params(params: Any) -> LoopParams:
    """The :class:`LoopParams` fields of a params dataclass that extends it."""
    names = {f.name for f in dataclasses.fields(LoopParams)}
    return LoopParams(**{k: getattr(params, k) for k in names})


@dataclass
class LoopResult:
    """Samples at every control instant up to the end (or the stop) of the run."""

    t_s: FloatArray
    q_rad: FloatArray
    qd_rad_s: FloatArray
    tau_nm: FloatArray
    n_clamped: int
    stopped_reason: str | None


def run_loop(
    plant: FingerDynamics,
    controller: Controller,
    q0_rad: FloatArray,
    qd0_rad_s: FloatArray,
    loop: LoopParams,
    limits: list[CommandLimits],
    *,
    joint_ranges_rad: FloatArray | None = None,
    on_step: Callable[[int, float], None] | None = None,
) -> LoopResult:
    """Run ``controller`` against ``plant`` for ``loop.duration_s`` of simulated time.

    Parameters
    ----------
    plant
        The simulated chain (possibly differing from the controller's model).
    controller
        Called once per control period with the latest feedback sample.
    q0_rad, qd0_rad_s
        Initial state.
    loop
        Rates, watchdog and injected fault.
    limits
        One torque limit per joint, applied to every command.
    joint_ranges_rad
        ``(4, 2)`` travel limits; a joint measured more than ``loop.range_margin_deg``
        outside them stops the motors.
    on_step
        Called as ``on_step(step, t_s)`` at the top of every control period (progress, tests).

    Returns
    -------
    LoopResult
        The true state and the applied torque at each control instant.
    """
    dt = 1.0 / loop.control_hz
    h = dt / loop.substeps
    n_steps = round(loop.duration_s * loop.control_hz) + 1
    watchdog = InputWatchdog(loop.watchdog_timeout_s, max_invalid=0)
    fault = loop.feedback_fault
    q, qd = np.array(q0_rad, dtype=np.float64), np.array(qd0_rad_s, dtype=np.float64)
    ts: list[float] = []
    qs: list[FloatArray] = []
    qds: list[FloatArray] = []
    taus: list[FloatArray] = []
    n_clamped = 0
    stopped: str | None = None
    sample = (q.copy(), qd.copy())
    try:
        for k in range(n_steps):
            t = k * dt
            if on_step is not None:
                on_step(k, t)
            faulty = fault is not None and t >= fault.start_s
            if faulty and fault is not None and fault.kind == "stale":
                pass  # no new sample: the controller keeps the last one, the watchdog is unfed
            elif faulty:
                sample = (np.full(4, np.nan), np.full(4, np.nan))
                watchdog.feed(t, False, "non-finite joint state")
            else:
                sample = (q.copy(), qd.copy())
                watchdog.feed(t, bool(np.isfinite(q).all() and np.isfinite(qd).all()))
            reason = watchdog.check(t)
            if reason is None and joint_ranges_rad is not None:
                margin = np.radians(loop.range_margin_deg) * np.array([-1.0, 1.0])
                reason = _range_violation(sample[0], joint_ranges_rad + margin, t)
            if reason is not None:
                # Stop the motors: the last instant is recorded with zero torque.
                ts.append(t)
                qs.append(q.copy())
                qds.append(qd.copy())
                taus.append(np.zeros(4))
                stopped = reason
                break
            wanted = controller(t, *sample)
            tau = np.empty(4)
            for j, lim in enumerate(limits):
                tau[j], moved = lim.clamp(wanted[j])
                n_clamped += int(moved)
            ts.append(t)
            qs.append(q.copy())
            qds.append(qd.copy())
            taus.append(tau)
            if k == n_steps - 1:
                break
            for _ in range(loop.substeps):
                q, qd = rk4_step(plant, q, qd, tau, h)
    except KeyboardInterrupt:
        stopped = "interrupted"
    n = min(len(ts), len(qs), len(qds), len(taus))
    return LoopResult(
        t_s=np.asarray(ts[:n]),
        q_rad=np.asarray(qs[:n]).reshape(n, 4),
        qd_rad_s=np.asarray(qds[:n]).reshape(n, 4),
        tau_nm=np.asarray(taus[:n]).reshape(n, 4),
        n_clamped=n_clamped,
        stopped_reason=stopped,
    )


def _range_violation(q_rad: FloatArray, ranges_rad: FloatArray, t_s: float) -> str | None:
    outside = (q_rad < ranges_rad[:, 0]) | (q_rad > ranges_rad[:, 1])
    if not outside.any():
        return None
    j = int(np.argmax(outside))
    lo, hi = np.degrees(ranges_rad[j])
    return (
        f"joint {JOINT_NAMES[j]} at {np.degrees(q_rad[j]):.2f} deg left its range "
        f"[{lo:.1f}, {hi:.1f}] at t={t_s:.3f} s"
    )


def quintic_profile(t_s: FloatArray, move_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Minimum-jerk blend from 0 to 1 over ``move_s`` and its first two time derivatives.

    ``s = 10 u^3 - 15 u^4 + 6 u^5`` with ``u = t / move_s`` clipped to [0, 1]: zero velocity and
    acceleration at both ends, so the reference starts from and settles at rest.
    """
    u = np.clip(np.asarray(t_s, dtype=np.float64) / move_s, 0.0, 1.0)
    s = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    sd = 30.0 * u**2 * (1.0 - u) ** 2 / move_s
    sdd = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / move_s**2
    return s, sd, sdd


def seeded_plant(model: M, params: LoopParams, seed: int) -> M:
    """The plant the controller does not know exactly: ``model`` with the mass error of
    ``params.plant_mass_error`` drawn from ``seed``."""
    return perturbed_plant(model, params.plant_mass_error, np.random.default_rng(seed))


def run_chain(
    plant: FingerDynamics,
    controller: Controller,
    q0_rad: FloatArray,
    params: LoopParams,
    rig_cfg: RigConfig,
    **loop_kwargs: Any,
) -> LoopResult:
    """:func:`run_loop` from rest at ``q0_rad``: the torques inside the tendon limits of
    ``rig_cfg`` (:func:`torque_limits`), the joints watched against their travel."""
    return run_loop(
        plant,
        controller,
        q0_rad,
        np.zeros(4),
        split_loop_params(params),
        torque_limits(rig_cfg),
        joint_ranges_rad=travel_limits_rad(rig_cfg),
        **loop_kwargs,
    )


def chain_run(
    name: str,
    result: LoopResult,
    traces: dict[str, FloatArray],
    metrics: dict[str, float],
    rig_cfg: RigConfig,
    tendon_tolerance_frac: float,
    reference: dict[str, str],
    extra: dict[str, Any],
) -> ControlRun:
    """The run as a :class:`ControlRun`: ``traces`` and ``metrics`` followed by what every chain
    controller reports, the torques, the tendon tensions they need and the loop's figures."""
    tendons = tendon_report(
        TendonMap.from_config(rig_cfg), result.q_rad, result.tau_nm, tendon_tolerance_frac
    )
    traces = dict(traces)
    for j, joint in enumerate(JOINT_NAMES):
        traces[f"tau_{joint}_nmm"] = result.tau_nm[:, j] * 1e3
    traces.update(tendons.traces())
    tau_max = np.array([lim.high for lim in torque_limits(rig_cfg)])
    metrics = {
        **metrics,
        "max_torque_fraction": float((np.abs(result.tau_nm) / tau_max).max())
        if result.tau_nm.size
        else 0.0,
        **tendons.metrics(),
        "clamped_commands": float(result.n_clamped),
        "duration_s": float(result.t_s[-1]) if result.t_s.size else 0.0,
        "completed": float(result.stopped_reason is None),
    }
    return ControlRun(
        name=name,
        t_s=result.t_s,
        traces=traces,
        metrics=metrics,
        stopped_reason=result.stopped_reason,
        reference=reference,
        extra=extra,
    )


def torque_limits(rig_cfg: RigConfig) -> list[CommandLimits]:
    """Per-joint torque limits in N m, in ``q`` order (abduction, MCP, PIP, DIP).

    The tendon force stays under ``motor.max_tendon_force_n`` (5 N, thesis ch. VI 2); through the
    extensor arc radius ``r`` of Table 6 (the moment arm of either tendon, which agree within a
    few per cent at the straight pose) that bounds each flexion torque to ``+-F_max r``. The
    abduction joint has no tendon on the prototype: ``finger.abduction_moment_arm_mm`` (assumed).
    """
    finger = rig_cfg.finger
    if finger.abduction_moment_arm_mm is None:
        raise ConfigError("rig.finger.abduction_moment_arm_mm: missing, the torque limits need it")
    f_max = rig_cfg.motor.max_tendon_force_n
    r = finger.tendon.r_mm
    arms_mm = (finger.abduction_moment_arm_mm, r.mcp, r.pip, r.dip)
    return [CommandLimits(-f_max * a * 1e-3, f_max * a * 1e-3) for a in arms_mm]


def joint_limits_rad(rig_cfg: RigConfig) -> FloatArray:
    """Joint ranges ``(4, 2)`` in rad, ``q`` order: abduction, then the operating ranges."""
    return _q_ranges_rad(rig_cfg, rig_cfg.finger.operating_deg)


def travel_limits_rad(rig_cfg: RigConfig) -> FloatArray:
    """Where a joint must never be ``(4, 2)`` in rad: abduction range, then the hard stops."""
    return _q_ranges_rad(rig_cfg, rig_cfg.finger.hard_stops_deg)


def _q_ranges_rad(rig_cfg: RigConfig, flexion_deg: JointRangesDeg) -> FloatArray:
    """The abduction range, then ``flexion_deg``'s MCP, PIP and DIP ranges, in ``q`` order."""
    finger = rig_cfg.finger
    if finger.abduction_deg is None:
        raise ConfigError("rig.finger.abduction_deg: missing, the finger dynamics need it")
    q = [finger.abduction_deg, flexion_deg.mcp, flexion_deg.pip, flexion_deg.dip]
    return np.radians(np.array(q, dtype=np.float64))
