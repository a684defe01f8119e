"""Joint-space computed-torque control of the finger chain (thesis ch. IV 2, eqs. 26-27, Fig. 29).

``tau = M(q) (qdd_d - Kv edot - Kp e) + C(q, qd) qd + N(q)`` on the thesis's trajectory (Fig.
30: MCP and PIP flexing to 10 deg by minimum jerk), against a plant whose link masses differ
from the model's by a seeded few per cent. See docs/controllers.md, "Chain dynamics".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rig.config import ConfigError, RigConfig
from rig.controllers.chain.loop import (
    Controller,
    LoopResult,
    TrackingGains,
    chain_run,
    joint_limits_rad,
    parse_params,
    quintic_profile,
    run_chain,
    seeded_plant,
)
from rig.controllers.safety import CommandLimits, ControlRun
from rig.dynamics import JOINT_NAMES, FingerDynamics

FloatArray = NDArray[np.float64]


@dataclass
class ComputedTorqueParams(TrackingGains):
    """``params:`` of ``configs/controller/computed_torque.yaml``; joints in the thesis's order.

    The gains act on the joint error; the integral one is not in the thesis's eq. 27.
    """

    #: Reference start and end, deg, (abduction, MCP, PIP, DIP).
    start_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    end_deg: list[float] = field(default_factory=lambda: [0.0, 10.0, 10.0, 0.0])
    #: Hold at the start posture first, so the loop has settled when the move begins (the
    #: thesis's Fig. 30 starts from rest on the trajectory); tracking metrics exclude it.
    settle_s: float = field(default=0.0, metadata={"ge": 0.0, "finite": True})
    #: Time of the minimum-jerk move; the rest of ``duration_s`` holds the end posture.
    move_s: float = field(default=1.5, metadata={"gt": 0.0, "finite": True})
    #: PD gains of eq. 27 (acceleration per rad and per rad/s).
    kp_1_s2: float = field(default=10000.0, metadata={"gt": 0.0, "finite": True})
    kv_1_s: float = field(default=200.0, metadata={"ge": 0.0, "finite": True})

    def __validate__(self, path: str) -> None:
        for key in ("start_deg", "end_deg"):
            if not all(np.isfinite(getattr(self, key))):
                raise ConfigError(f"{path}.{key}: must be finite numbers")
            if len(getattr(self, key)) != len(JOINT_NAMES):
                raise ConfigError(f"{path}.{key}: four angles (abd, mcp, pip, dip) expected")


def check_params(params: dict[str, Any], rig_cfg: RigConfig) -> ComputedTorqueParams:
    """Typed params; the start and end postures inside the joint ranges, or refused."""
    p: ComputedTorqueParams = parse_params(ComputedTorqueParams, params, "computed_torque")
    check_postures(p, rig_cfg, "computed_torque")
    return p


def check_postures(p: ComputedTorqueParams, rig_cfg: RigConfig, name: str) -> None:
    """``start_deg`` and ``end_deg`` inside the joint ranges, or a :class:`ConfigError`."""
    ranges = np.degrees(joint_limits_rad(rig_cfg))
    for key in ("start_deg", "end_deg"):
        for j, value in enumerate(getattr(p, key)):
            lo, hi = ranges[j]
            if not lo - 1e-9 <= value <= hi + 1e-9:
                source = "abduction_deg" if j == 0 else f"operating_deg.{JOINT_NAMES[j]}"
                raise ConfigError(
                    f"controller {name!r}: controller.params.{key}[{j}]: "
                    f"{JOINT_NAMES[j]} at {value:g} deg is outside its range {lo:g}-{hi:g} deg "
                    f"(rig.finger.{source})"
                )


def joint_reference(
    t_s: FloatArray | float,
    start_rad: FloatArray,
    end_rad: FloatArray,
    move_s: float,
    settle_s: float = 0.0,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Reference position, velocity and acceleration, each ``(len(t_s), 4)``.

    Holds ``start_rad`` until ``settle_s``, moves by minimum jerk over ``move_s``, then holds.
    """
    s, sd, sdd = quintic_profile(np.atleast_1d(t_s) - settle_s, move_s)
    delta = end_rad - start_rad
    return (
        start_rad + s[:, None] * delta,
        sd[:, None] * delta,
        sdd[:, None] * delta,
    )


def joint_reference_at(
    t_s: float, start_rad: FloatArray, end_rad: FloatArray, params: Any
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`joint_reference` at one instant, each ``(4,)`` (``params``: ``move_s``,
    ``settle_s``)."""
    q, qd, qdd = joint_reference(t_s, start_rad, end_rad, params.move_s, params.settle_s)
    return q[0], qd[0], qdd[0]


def computed_torque(
    model: FingerDynamics,
    q_rad: FloatArray,
    qd_rad_s: FloatArray,
    q_ref_rad: FloatArray,
    qd_ref_rad_s: FloatArray,
    qdd_ref_rad_s2: FloatArray,
    kp_1_s2: float,
    kv_1_s: float,
    ki_1_s3: float = 0.0,
    e_int_rad_s: FloatArray | float = 0.0,
) -> FloatArray:
    """Eq. 27: ``tau = M(q) (qdd_d - Kv edot - Kp e - Ki int e) + C(q, qd) qd + N(q)`` in N m.

    With ``ki_1_s3 = 0`` this is exactly the thesis's law; the integral of the error
    ``e_int_rad_s`` is kept by the caller.
    """
    e = q_rad - q_ref_rad
    u = qdd_ref_rad_s2 - kv_1_s * (qd_rad_s - qd_ref_rad_s) - kp_1_s2 * e - ki_1_s3 * e_int_rad_s
    return model.inverse_dynamics(q_rad, qd_rad_s, u)


def joint_law(
    model: FingerDynamics,
    start_rad: FloatArray,
    end_rad: FloatArray,
    params: Any,
) -> Controller:
    """Eq. 27 on the minimum-jerk reference from ``start_rad`` to ``end_rad``, as a controller
    that keeps the integral of its joint error; ``params`` gives the gains (``kp_1_s2``,
    ``kv_1_s``, ``ki_1_s3``), ``move_s``, ``settle_s`` and ``control_hz``."""
    dt = 1.0 / params.control_hz
    e_int = np.zeros(4)

    def control(t: float, q: FloatArray, qd: FloatArray) -> FloatArray:
        nonlocal e_int
        q_ref, qd_ref, qdd_ref = joint_reference_at(t, start_rad, end_rad, params)
        tau = computed_torque(
            model, q, qd, q_ref, qd_ref, qdd_ref, params.kp_1_s2, params.kv_1_s,
            params.ki_1_s3, e_int,
        )  # fmt: skip
        e_int = e_int + (q - q_ref) * dt
        return tau

    return control


def simulate(
    params: ComputedTorqueParams, rig_cfg: RigConfig, seed: int, **loop_kwargs: Any
) -> tuple[LoopResult, FloatArray, FingerDynamics]:
    """Run the loop; return it, the reference at its instants (rad) and the plant."""
    model = FingerDynamics.from_config(rig_cfg.finger)
    plant = seeded_plant(model, params, seed)
    # Travel limits: the reference never leaves the joint ranges (abduction, operating ranges).
    ranges = joint_limits_rad(rig_cfg)
    travel = [CommandLimits(float(lo), float(hi)) for lo, hi in ranges]
    start = np.array([travel[j].clamp(v)[0] for j, v in enumerate(np.radians(params.start_deg))])
    end = np.array([travel[j].clamp(v)[0] for j, v in enumerate(np.radians(params.end_deg))])
    control = joint_law(model, start, end, params)
    return (*track_joints(plant, control, start, end, params, rig_cfg, **loop_kwargs), plant)


def track_joints(
    plant: FingerDynamics,
    control: Controller,
    start_rad: FloatArray,
    end_rad: FloatArray,
    params: Any,
    rig_cfg: RigConfig,
    **loop_kwargs: Any,
) -> tuple[LoopResult, FloatArray]:
    """Run ``control`` from rest at ``start_rad``; return the run and its joint reference (rad)
    at each instant (``params``: ``move_s``, ``settle_s`` and the loop's settings)."""
    result = run_chain(plant, control, start_rad, params, rig_cfg, **loop_kwargs)
    q_ref, _, _ = joint_reference(result.t_s, start_rad, end_rad, params.move_s, params.settle_s)
    return result, q_ref


def run_closed_loop(
    params: dict[str, Any], rig_cfg: RigConfig, seed: int, **loop_kwargs: Any
) -> ControlRun:
    """The thesis's computed-torque run on the twin, as a :class:`ControlRun`.

    Parameters
    ----------
    params
        ``params:`` of ``configs/controller/computed_torque.yaml``
        (:class:`ComputedTorqueParams`).
    rig_cfg
        The rig: link lengths, masses, joint ranges, tendon force limit.
    seed
        Seeds the plant's mass error.
    loop_kwargs
        Passed to :func:`rig.controllers.chain.loop.run_loop` (``on_step``).

    Returns
    -------
    ControlRun
        Traces per joint (``<joint>_deg`` with ``<joint>_ref_deg``, ``tau_<joint>_nmm``), the
        joint error, the tendon tensions the torques need (``flexor_n``, ``extensor_n``,
        ``tendon_residual_nmm``), and metrics ``max_error_deg``, ``rms_error_deg``, per-joint
        maxima, ``max_torque_fraction``, ``tendon_infeasible_fraction``, ``clamped_commands``,
        ``completed``.
    """
    p = check_params(params, rig_cfg)
    result, q_ref, plant = simulate(p, rig_cfg, seed, **loop_kwargs)
    return joint_tracking_run(
        "computed_torque", p.settle_s, p.tendon_tolerance_frac, rig_cfg, result, q_ref, plant
    )


def joint_tracking_run(
    name: str,
    settle_s: float,
    tendon_tolerance_frac: float,
    rig_cfg: RigConfig,
    result: LoopResult,
    q_ref: FloatArray,
    plant: FingerDynamics,
) -> ControlRun:
    """A joint-space run's traces and metrics, with the tendon tensions its torques need."""
    q_deg, ref_deg = np.degrees(result.q_rad), np.degrees(q_ref)
    err_all = q_deg - ref_deg
    tracking = result.t_s >= settle_s
    err = err_all[tracking]
    abs_err = np.abs(err)
    traces: dict[str, FloatArray] = {}
    reference: dict[str, str] = {}
    for j, joint in enumerate(JOINT_NAMES):
        traces[f"{joint}_deg"] = q_deg[:, j]
        traces[f"{joint}_ref_deg"] = ref_deg[:, j]
        reference[f"{joint}_deg"] = f"{joint}_ref_deg"
    traces["error_deg"] = np.abs(err_all).max(axis=1) if len(err_all) else np.zeros(0)
    metrics: dict[str, float] = {
        "max_error_deg": float(abs_err.max()) if abs_err.size else float("nan"),
        "rms_error_deg": float(np.sqrt(np.mean(err**2))) if err.size else float("nan"),
        "final_error_deg": float(abs_err[-1].max()) if abs_err.size else float("nan"),
        **{
            f"max_error_{joint}_deg": float(abs_err[:, j].max()) if abs_err.size else float("nan")
            for j, joint in enumerate(JOINT_NAMES)
        },
        "max_settle_error_deg": float(np.abs(err_all[~tracking]).max())
        if (~tracking).any()
        else 0.0,
    }
    extra = {"plant_masses_kg": list(plant.link_masses_kg)}
    return chain_run(
        name, result, traces, metrics, rig_cfg, tendon_tolerance_frac, reference, extra
    )
