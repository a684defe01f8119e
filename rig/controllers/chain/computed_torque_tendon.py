"""Computed-torque control through the two tendons: what the motors can do.

The law controls the two tendon excursions ``y = l(q)`` the flexor and extensor act on directly
(collocated computed torque), the tensions kept inside ``[0, F_max]``
(:func:`rig.controllers.chain.tendons.box_least_squares`); the third motion is left to the hood
springs of the plant (:class:`rig.dynamics.SprungChain`). The same run drives the same plant with
the joint-torque law for comparison (``torque_version_*``). See docs/controllers.md,
"``computed_torque_tendon``: commanding the tensions".
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rig.config import ConfigError, RigConfig
from rig.controllers.chain.computed_torque import (
    joint_law,
    joint_reference_at,
    joint_tracking_run,
    track_joints,
)
from rig.controllers.chain.loop import LoopResult, TrackingGains, parse_params, seeded_plant
from rig.controllers.chain.tendons import box_least_squares
from rig.controllers.safety import ControlRun
from rig.dynamics import SprungChain, sprung_chain
from rig.kinematics import tendon_commands_from_total, tendon_excursions, tendon_jacobian_mm_per_rad

FloatArray = NDArray[np.float64]

NAME = "computed_torque_tendon"
_S = np.diag([1.0, -1.0])


@dataclass
class TendonComputedTorqueParams(TrackingGains):
    """``params:`` of ``configs/controller/computed_torque_tendon.yaml``; eq. 27's gains act on
    the tendon excursions (and on the joints, for the torque version)."""

    #: Total flexion whose protocol tendon command fixes the start and end postures, deg.
    start_total_deg: float = field(default=60.0, metadata={"ge": 0.0, "finite": True})
    end_total_deg: float = field(default=90.0, metadata={"ge": 0.0, "finite": True})
    settle_s: float = field(default=0.0, metadata={"ge": 0.0, "finite": True})
    move_s: float = field(default=1.2, metadata={"gt": 0.0, "finite": True})


class TendonChain:
    """The tendon excursions ``l(q)`` (m) and their Jacobian ``J_l`` (m/rad, ``q`` order)."""

    def __init__(self, finger: Any) -> None:
        self.finger = finger

    def lengths_m(self, q_rad: FloatArray) -> FloatArray:
        """``(..., 2)``: flexor taken up and extensor released from the straight pose."""
        d = np.degrees(np.asarray(q_rad, dtype=np.float64))
        f, e = tendon_excursions(d[..., 3], d[..., 2], d[..., 1], finger=self.finger)
        return np.stack([f, e], axis=-1) * 1e-3

    def jacobian_m(self, q_rad: FloatArray) -> FloatArray:
        """``(..., 2, 4)``: ``dl/dq``, zero for abduction."""
        d = np.degrees(np.asarray(q_rad, dtype=np.float64))
        jac = tendon_jacobian_mm_per_rad(d[..., 3], d[..., 2], d[..., 1], finger=self.finger)
        out = np.zeros((*d.shape[:-1], 2, 4))
        out[..., 1:] = jac[..., ::-1] * 1e-3
        return out

    def rates(self, q_rad: FloatArray, qd_rad_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``J_l`` at ``q`` and ``Jdot_l qd`` (central difference along ``qd``, one call)."""
        h = 1e-6
        pts = np.stack([q_rad, q_rad + h * qd_rad_s, q_rad - h * qd_rad_s])
        jac = self.jacobian_m(pts)
        return jac[0], (jac[1] - jac[2]) @ qd_rad_s / (2.0 * h)


def tendon_equilibrium(
    model: SprungChain, chain: TendonChain, lengths_m: FloatArray, q0_rad: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Posture and tensions (N) where the sprung chain rests with its tendons at ``lengths_m``.

    Newton on ``J_l^T S f + tau_s(q) - N(q) = 0`` (flexion joints) and ``l(q) = lengths``:
    five equations in the three flexion angles and the two tensions.
    """

    def resid(x: FloatArray) -> FloatArray:
        q = np.r_[0.0, x[:3]]
        tau = chain.jacobian_m(q).T @ _S @ x[3:] + model.spring_torque(q)
        return np.r_[
            (tau - model.gravity_torque(q))[1:] * 1e3, (chain.lengths_m(q) - lengths_m) * 1e3
        ]

    x = np.r_[np.asarray(q0_rad, dtype=np.float64)[1:], 1.0, 1.0]
    h = 1e-7
    for _ in range(50):
        r = resid(x)
        if np.abs(r).max() < 1e-10:
            break
        jac = np.array([(resid(x + e) - resid(x - e)) / (2 * h) for e in np.eye(5) * h]).T
        x = x - np.linalg.solve(jac, r)
    return np.r_[0.0, x[:3]], x[3:]


def reference_postures(
    p: TendonComputedTorqueParams, rig_cfg: RigConfig
) -> tuple[FloatArray, FloatArray]:
    """Start and end postures (rad, ``q`` order): equilibria at the commanded tendon travels.

    Raises
    ------
    ConfigError
        When an equilibrium leaves the joint ranges or needs a tendon to push.
    """
    model = sprung_chain(rig_cfg)
    chain = TendonChain(rig_cfg.finger)
    out = []
    ranges = np.radians(
        [rig_cfg.finger.abduction_deg or [0.0, 0.0]]
        + [getattr(rig_cfg.finger.operating_deg, j) for j in ("mcp", "pip", "dip")]
    )
    for key in ("start_total_deg", "end_total_deg"):
        total = getattr(p, key)
        joints_deg, flexor_mm, extensor_mm = tendon_commands_from_total(
            total, finger=rig_cfg.finger
        )
        guess = np.r_[0.0, np.radians(np.asarray(joints_deg)[::-1])]
        lengths = np.array([float(flexor_mm), float(extensor_mm)]) * 1e-3
        q, f = tendon_equilibrium(model, chain, lengths, guess)
        inside = np.all((q >= ranges[:, 0] - 1e-9) & (q <= ranges[:, 1] + 1e-9))
        if not inside or np.any(f < 0) or np.any(f > rig_cfg.motor.max_tendon_force_n):
            raise ConfigError(
                f"controller {NAME!r}: controller.params.{key}: at {total:g} deg the tendons hold "
                f"the finger at {np.degrees(q[1:]).round(1)} deg (MCP, PIP, DIP) with "
                f"{f.round(2)} N, outside the operating ranges or 0-"
                f"{rig_cfg.motor.max_tendon_force_n:g} N"
            )
        out.append(q)
    return out[0], out[1]


def check_params(params: dict[str, Any], rig_cfg: RigConfig) -> TendonComputedTorqueParams:
    """Typed params whose start and end the two tendons can hold, or a :class:`ConfigError`."""
    p: TendonComputedTorqueParams = parse_params(TendonComputedTorqueParams, params, NAME)
    reference_postures(p, rig_cfg)
    return p


def _run(
    p: TendonComputedTorqueParams,
    rig_cfg: RigConfig,
    seed: int,
    postures: tuple[FloatArray, FloatArray],
    tendon_driven: bool,
    **kw: Any,
) -> tuple[LoopResult, FloatArray, SprungChain]:
    model = sprung_chain(rig_cfg)
    plant = seeded_plant(model, p, seed)
    start, end = postures
    if not tendon_driven:
        # Eq. 27 with the springs in its model: the law cancels them.
        law = joint_law(model, start, end, p)

        def torque(t: float, q: FloatArray, qd: FloatArray) -> FloatArray:
            return law(t, q, qd) - model.spring_torque(q)

        return (*track_joints(plant, torque, start, end, p, rig_cfg, **kw), plant)
    chain = TendonChain(rig_cfg.finger)
    f_max = float(rig_cfg.motor.max_tendon_force_n)
    dt = 1.0 / p.control_hz
    e_int = np.zeros(2)

    def control(t: float, q: FloatArray, qd: FloatArray) -> FloatArray:
        nonlocal e_int
        q_ref, qd_ref, qdd_ref = joint_reference_at(t, start, end, p)
        jac, jdot_qd = chain.rates(q, qd)
        jac_ref, jdot_ref = chain.rates(q_ref, qd_ref)
        y, y_ref = chain.lengths_m(np.stack([q, q_ref]))
        e = y - y_ref
        v = (
            jac_ref @ qdd_ref + jdot_ref
            - p.kv_1_s * (jac @ qd - jac_ref @ qd_ref) - p.kp_1_s2 * e - p.ki_1_s3 * e_int
        )  # fmt: skip
        e_int = e_int + e * dt
        m, cqd, n = model.terms(q, qd)
        m_inv_jt = np.linalg.solve(m, jac.T)
        gain = jac @ m_inv_jt @ _S  # excursion acceleration per newton of tension
        drift = m_inv_jt.T @ (model.spring_torque(q) - cqd - n) + jdot_qd
        wanted = np.linalg.solve(gain, v - drift)
        f, _ = box_least_squares(gain, gain @ wanted, 0.0, f_max)
        return jac.T @ _S @ f

    return (*track_joints(plant, control, start, end, p, rig_cfg, **kw), plant)


def run_closed_loop(
    params: dict[str, Any], rig_cfg: RigConfig, seed: int, **loop_kwargs: Any
) -> ControlRun:
    """The tendon-driven run and, on the same plant and reference, the joint-torque law.

    Returns
    -------
    ControlRun
        The traces and metrics of :func:`.computed_torque.run_closed_loop` for the tendon-driven
        run (its torques are ``J_l^T S f``, so ``tendon_infeasible_fraction`` is 0), plus
        ``torque_version_<metric>`` for the joint-torque law (``rms_error_deg``,
        ``max_error_deg``, ``tendon_infeasible_fraction``, ``completed``).
    """
    p: TendonComputedTorqueParams = parse_params(TendonComputedTorqueParams, params, NAME)
    postures = reference_postures(p, rig_cfg)  # refuses what check_params refuses
    result, q_ref, plant = _run(p, rig_cfg, seed, postures, True, **loop_kwargs)
    run = joint_tracking_run(NAME, p.settle_s, p.tendon_tolerance_frac, rig_cfg, result, q_ref,
                             plant)  # fmt: skip
    t_result, t_ref, t_plant = _run(p, rig_cfg, seed, postures, False)
    versus = joint_tracking_run("computed_torque", p.settle_s, p.tendon_tolerance_frac, rig_cfg,
                                t_result, t_ref, t_plant)  # fmt: skip
    metrics = dict(run.metrics)
    for key in ("rms_error_deg", "max_error_deg", "tendon_infeasible_fraction", "completed"):
        metrics[f"torque_version_{key}"] = versus.metrics[key]
    return dataclasses.replace(run, metrics=metrics)
