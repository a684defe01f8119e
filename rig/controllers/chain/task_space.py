"""Task-space control of the fingertip along the thesis's surface (thesis ch. IV 2, eqs. 28-29).

The operational-space computed-torque law (``G = I``, ``f_N = 0``) drives the tip along
``z = p1 x^2 + p2 x + p3`` (Fig. 32), the redundant fourth joint kept off its limits in the null
space. The thesis's frame is the base frame turned half a turn about ``x``
(:data:`THESIS_TO_BASE`); traces and errors are reported in it, as its Figs. 33-35. Why that
frame, and the defaults: docs/controllers.md, "Chain dynamics".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rig.config import RANGE, ConfigError, RigConfig
from rig.controllers.chain.loop import (
    LoopResult,
    TrackingGains,
    chain_run,
    joint_limits_rad,
    parse_params,
    run_chain,
    seeded_plant,
)
from rig.controllers.safety import ControlRun
from rig.dynamics import JOINT_NAMES, FingerDynamics

FloatArray = NDArray[np.float64]

#: Seed frame -> base frame (half a turn about x; docs/controllers.md, "Chain dynamics").
THESIS_TO_BASE = np.diag([1.0, -1.0, -1.0])


@dataclass
class TaskSpaceParams(TrackingGains):
    """``params:`` of ``configs/controller/task_space.yaml``; the gains act on the tip's
    position in the task space (eq. 28)."""

    #: Surface ``z = p1 x^2 + p2 x + p3`` in the thesis frame, metres (Fig. 32).
    surface_p: list[float] = field(default_factory=lambda: [-13.7, 0.003053, 0.072])
    #: The path's ``x`` goes from the first value to the second and back over ``period_s``.
    x_range_m: list[float] = field(default_factory=lambda: [0.020, 0.030], metadata=RANGE)
    #: Sideways excursion: ``y`` goes out to ``y_amplitude_m`` and back with ``x`` (abduction;
    #: 0 keeps the path in the flexion plane).
    y_amplitude_m: float = field(default=0.0, metadata={"finite": True})
    period_s: float = field(default=3.0, metadata={"gt": 0.0, "finite": True})
    #: Hold at the path start first, so the loop has settled; tracking metrics exclude it.
    settle_s: float = field(default=0.3, metadata={"ge": 0.0, "finite": True})
    #: Null space: gain on the joint-range barrier (pushes every joint away from its operating
    #: limits), and damping of the self-motion.
    kn_1_s2: float = field(default=25.0, metadata={"ge": 0.0, "finite": True})
    dn_1_s: float = field(default=10.0, metadata={"ge": 0.0, "finite": True})
    #: Where the start-pose search begins (deg, abd/mcp/pip/dip); a curled posture.
    posture_deg: list[float] = field(default_factory=lambda: [0.0, 76.0, 56.0, 58.0])

    def __validate__(self, path: str) -> None:
        if len(self.surface_p) != 3:
            raise ConfigError(f"{path}.surface_p: three coefficients [p1, p2, p3] expected")
        if len(self.posture_deg) != len(JOINT_NAMES):
            raise ConfigError(f"{path}.posture_deg: four angles (abd, mcp, pip, dip) expected")
        for key in ("surface_p", "x_range_m", "posture_deg"):
            if not all(np.isfinite(getattr(self, key))):
                raise ConfigError(f"{path}.{key}: must be finite numbers")


def surface_z_m(x_m: FloatArray | float, p: list[float]) -> FloatArray:
    """The thesis's surface height ``p1 x^2 + p2 x + p3`` at ``x_m``."""
    x = np.asarray(x_m, dtype=np.float64)
    return p[0] * x**2 + p[1] * x + p[2]


def path_reference(
    t_s: FloatArray | float, params: TaskSpaceParams
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Desired tip position, velocity, acceleration in the thesis frame, each ``(len(t), 3)``.

    ``x`` follows a raised cosine from ``x_range_m[0]`` to ``[1]`` and back, ``y`` one from 0
    to ``y_amplitude_m`` and back, ``z`` the surface; holds the start before ``settle_s`` and
    the end after the period.
    """
    t = np.atleast_1d(np.asarray(t_s, dtype=np.float64)) - params.settle_s
    moving = (t >= 0.0) & (t <= params.period_s)
    phase = 2.0 * np.pi * np.clip(t, 0.0, params.period_s) / params.period_s
    rate = 2.0 * np.pi / params.period_s
    lo, hi = params.x_range_m
    half = 0.5 * (hi - lo)
    amp = params.y_amplitude_m
    x = lo + half * (1.0 - np.cos(phase))
    xd = np.where(moving, half * rate * np.sin(phase), 0.0)
    xdd = np.where(moving, half * rate**2 * np.cos(phase), 0.0)
    y = 0.5 * amp * (1.0 - np.cos(phase))
    yd = np.where(moving, 0.5 * amp * rate * np.sin(phase), 0.0)
    ydd = np.where(moving, 0.5 * amp * rate**2 * np.cos(phase), 0.0)
    p1, p2, _ = params.surface_p
    slope = 2.0 * p1 * x + p2
    z = surface_z_m(x, params.surface_p)
    zd = slope * xd
    zdd = 2.0 * p1 * xd**2 + slope * xdd
    return (
        np.stack([x, y, z], axis=-1),
        np.stack([xd, yd, zd], axis=-1),
        np.stack([xdd, ydd, zdd], axis=-1),
    )


def range_barrier_rad(q_rad: FloatArray, ranges_rad: FloatArray) -> FloatArray:
    """Descent direction of ``-sum log((q - lo)(hi - q))``, scaled by the half-range squared.

    Near the middle of a range it is about ``-2 (q - mid)``; it grows without bound at the
    limits, so a null-space motion along it keeps every joint inside its range.
    """
    lo, hi = ranges_rad[:, 0], ranges_rad[:, 1]
    half = 0.5 * (hi - lo)
    # Outside a range (never in a healthy run) the push is capped rather than undefined.
    gap_lo = np.maximum(q_rad - lo, 0.02 * half)
    gap_hi = np.maximum(hi - q_rad, 0.02 * half)
    return -(half**2) * (1.0 / gap_hi - 1.0 / gap_lo)


def solve_ik(
    model: FingerDynamics,
    target_base_m: FloatArray,
    start_rad: FloatArray,
    ranges_rad: FloatArray,
    *,
    iterations: int = 1000,
    tol_rad: float = 1e-9,
) -> FloatArray:
    """Joint angles that put the tip at ``target_base_m`` with the joints as far inside
    ``ranges_rad`` as the null space allows (Newton steps plus a null-space barrier)."""
    q = start_rad.copy()
    for _ in range(iterations):
        err = target_base_m - model.tip_position(q)
        jac = model.tip_jacobian(q)
        pinv = jac.T @ np.linalg.inv(jac @ jac.T + 1e-12 * np.eye(3))
        null = (np.eye(4) - pinv @ jac) @ range_barrier_rad(q, ranges_rad)
        # Small null-space steps: the barrier is steep near the limits.
        null *= min(0.05, 0.01 / max(float(np.linalg.norm(null)), 1e-12))
        step = pinv @ err + null
        q = q + step
        if np.linalg.norm(step) < tol_rad:
            break
    return q


def task_space_torque(
    model: FingerDynamics,
    q_rad: FloatArray,
    qd_rad_s: FloatArray,
    u_m_s2: FloatArray,
    tau0_nm: FloatArray,
) -> FloatArray:
    """Eqs. 28-29 with ``G = I``, ``f_N = 0``: torques that give the tip the acceleration ``u``.

    ``tau = J^T L (u - Jdot qd) + C qd + N + (I - J^T Jbar^T) tau0`` with the operational-space
    inertia ``L = (J M^-1 J^T)^-1`` and ``Jbar = M^-1 J^T L``; ``tau0`` acts in the null space
    only, so the tip's acceleration is ``u`` whatever it is.
    """
    m, cqd, n = model.terms(q_rad, qd_rad_s)
    jac = model.tip_jacobian(q_rad)
    m_inv = np.linalg.inv(m)
    lam = np.linalg.inv(jac @ m_inv @ jac.T)
    jbar = m_inv @ jac.T @ lam
    tau_task = jac.T @ lam @ (u_m_s2 - model.tip_jacobian_dot_qd(q_rad, qd_rad_s))
    return tau_task + cqd + n + (np.eye(4) - jac.T @ jbar.T) @ tau0_nm


def run_closed_loop(
    params: dict[str, Any], rig_cfg: RigConfig, seed: int, **loop_kwargs: Any
) -> ControlRun:
    """The thesis's surface-following run on the twin, as a :class:`ControlRun`.

    ``params`` are those of ``configs/controller/task_space.yaml`` (:class:`TaskSpaceParams`);
    the rest as :func:`rig.controllers.chain.computed_torque.run_closed_loop`.

    Returns
    -------
    ControlRun
        Tip traces ``x_mm``/``y_mm``/``z_mm`` with references, the tracking error and the
        distance from the surface, joint angles and torques, the tendon tensions the torques
        need; metrics ``max_error_mm``, ``rms_error_mm``, ``max_surface_residual_mm``,
        ``min_joint_margin_deg``, ``tendon_infeasible_fraction``, ...
    """
    p = check_params(params, rig_cfg)
    model = FingerDynamics.from_config(rig_cfg.finger)
    plant = seeded_plant(model, p, seed)
    ranges = joint_limits_rad(rig_cfg)
    q0 = start_pose(p, model, ranges)
    dt = 1.0 / p.control_hz
    e_int = np.zeros(3)

    def control(t: float, q: FloatArray, qd: FloatArray) -> FloatArray:
        nonlocal e_int
        x_ref, xd_ref, xdd_ref = (THESIS_TO_BASE @ a[0] for a in path_reference(t, p))
        e = model.tip_position(q) - x_ref
        edot = model.tip_jacobian(q) @ qd - xd_ref
        u = xdd_ref - p.kv_1_s * edot - p.kp_1_s2 * e - p.ki_1_s3 * e_int
        e_int = e_int + e * dt
        # tau0 = M (I - J+ J) a0 makes the null-space acceleration exactly the Euclidean
        # projection of a0 (the J-bar projector then leaves it unchanged), so the self-motion
        # settles where the start-pose search does.
        jac = model.tip_jacobian(q)
        proj = np.eye(4) - np.linalg.pinv(jac) @ jac
        a0 = p.kn_1_s2 * range_barrier_rad(q, ranges) - p.dn_1_s * qd
        tau0 = model.mass_matrix(q) @ proj @ a0
        return task_space_torque(model, q, qd, u, tau0)

    result = run_chain(plant, control, q0, p, rig_cfg, **loop_kwargs)
    return _control_run(result, p, rig_cfg, model, ranges, plant)


def check_params(params: dict[str, Any], rig_cfg: RigConfig) -> TaskSpaceParams:
    """Typed params whose path starts where the finger can reach, or a :class:`ConfigError`."""
    p: TaskSpaceParams = parse_params(TaskSpaceParams, params, "task_space")
    start_pose(p, FingerDynamics.from_config(rig_cfg.finger), joint_limits_rad(rig_cfg))
    return p


def start_pose(p: TaskSpaceParams, model: FingerDynamics, ranges: FloatArray) -> FloatArray:
    """The joint angles that put the tip at the path's start inside ``ranges``, rad."""
    posture = np.radians(np.asarray(p.posture_deg, dtype=np.float64))
    x0_seed, _, _ = path_reference(0.0, p)
    q0 = solve_ik(model, THESIS_TO_BASE @ x0_seed[0], posture, ranges)
    reached = np.linalg.norm(model.tip_position(q0) - THESIS_TO_BASE @ x0_seed[0])
    outside = (q0 < ranges[:, 0]) | (q0 > ranges[:, 1])
    if reached > 1e-6 or outside.any():
        raise ConfigError(
            f"controller 'task_space': the path start {np.round(x0_seed[0] * 1e3, 2)} mm (seed "
            f"frame) is not reachable inside the joint ranges (best {np.degrees(q0).round(1)} "
            f"deg, {reached * 1e3:.2f} mm off); change controller.params.x_range_m"
        )
    return q0


def _control_run(
    result: LoopResult,
    p: TaskSpaceParams,
    rig_cfg: RigConfig,
    model: FingerDynamics,
    ranges: FloatArray,
    plant: FingerDynamics,
) -> ControlRun:
    tip_thesis = np.array([THESIS_TO_BASE @ model.tip_position(q) for q in result.q_rad])
    tip_thesis = tip_thesis.reshape(-1, 3)
    ref_thesis, _, _ = path_reference(result.t_s, p)
    ref_thesis = ref_thesis.reshape(-1, 3)
    err_mm = (tip_thesis - ref_thesis) * 1e3
    dist_mm = np.linalg.norm(err_mm, axis=1)
    residual_mm = (tip_thesis[:, 2] - surface_z_m(tip_thesis[:, 0], p.surface_p)) * 1e3
    tracking = result.t_s >= p.settle_s
    q_deg = np.degrees(result.q_rad)
    lo_deg, hi_deg = np.degrees(ranges[:, 0]), np.degrees(ranges[:, 1])
    margin = np.minimum(q_deg - lo_deg, hi_deg - q_deg)
    traces: dict[str, FloatArray] = {}
    reference: dict[str, str] = {}
    for a, axis in enumerate("xyz"):
        traces[f"{axis}_mm"] = tip_thesis[:, a] * 1e3
        traces[f"{axis}_ref_mm"] = ref_thesis[:, a] * 1e3
        reference[f"{axis}_mm"] = f"{axis}_ref_mm"
    traces["error_mm"] = dist_mm
    traces["surface_residual_mm"] = residual_mm
    for j, name in enumerate(JOINT_NAMES):
        traces[f"{name}_deg"] = q_deg[:, j]

    def peak(values: FloatArray) -> float:
        return float(np.abs(values).max()) if values.size else float("nan")

    metrics: dict[str, float] = {
        "max_error_mm": peak(dist_mm[tracking]),
        "rms_error_mm": float(np.sqrt(np.mean(dist_mm[tracking] ** 2)))
        if tracking.any()
        else float("nan"),
        **{f"max_error_{axis}_mm": peak(err_mm[tracking, a]) for a, axis in enumerate("xyz")},
        "max_surface_residual_mm": peak(residual_mm[tracking]),
        "max_settle_error_mm": peak(dist_mm[~tracking]) if (~tracking).any() else 0.0,
        "min_joint_margin_deg": float(margin.min()) if margin.size else float("nan"),
    }
    extra = {"q_rad": result.q_rad, "plant_masses_kg": list(plant.link_masses_kg)}
    return chain_run(
        "task_space", result, traces, metrics, rig_cfg, p.tendon_tolerance_frac, reference, extra
    )
