"""Closed-loop simulation of the finger chain under a torque controller (numpy only).

The plant is :class:`rig.controllers.chain.dynamics.FingerDynamics` integrated by RK4 under a
zero-order-held torque; the controller runs at ``control_hz`` on sampled joint feedback, and
every torque goes through the per-joint :class:`~rig.controllers.safety.CommandLimits`. The
feedback passes an :class:`~rig.controllers.safety.InputWatchdog`: a stale or invalid state
stops the motors (zero torque) and ends the run; Ctrl-C (``KeyboardInterrupt``) ends it with
``stopped_reason="interrupted"`` and everything recorded so far. A feedback fault can be
injected from the controller's params (``feedback_fault: {kind: stale|invalid, start_s: ...}``)
so the stop path runs on the twin exactly as it would on the rig.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rig.config import ConfigError, from_dict, validate
from rig.controllers.chain.dynamics import JOINT_NAMES, FingerDynamics
from rig.controllers.safety import CommandLimits, InputWatchdog

FloatArray = NDArray[np.float64]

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


@dataclass(frozen=True)
class SprungChain(FingerDynamics):
    """The chain with the finger's hood springs on its flexion joints: ``tau_s = -K q``.

    The tendon-driven finger's own elastic return (``rig.twin.finger.joint_stiffness_nmm_per_rad``
    in the twin's statics), which alone holds the motion two tendons leave free.
    """

    #: ``K`` per joint in ``q`` order (abduction, MCP, PIP, DIP), N m / rad.
    spring_nm_per_rad: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def spring_torque(self, q_rad: FloatArray) -> FloatArray:
        """``-K q`` in N m."""
        return -np.asarray(self.spring_nm_per_rad) * np.asarray(q_rad, dtype=np.float64)

    def forward_dynamics(self, q_rad: Any, qd_rad_s: Any, tau_nm: Any) -> FloatArray:
        """Joint accelerations under ``tau_nm`` and the springs, rad/s^2."""
        return super().forward_dynamics(
            q_rad, qd_rad_s, np.asarray(tau_nm, dtype=np.float64) + self.spring_torque(q_rad)
        )


def sprung_chain(rig_cfg: Any) -> SprungChain:
    """The chain of ``rig.finger`` with the twin's nominal hood springs (``rig.twin.finger``).

    Raises
    ------
    ConfigError
        Without a ``twin:`` block (the springs are the twin's).
    """
    twin = getattr(rig_cfg, "twin", None)
    if twin is None or not hasattr(twin, "finger"):
        raise ConfigError(
            "rig.twin.finger.joint_stiffness_nmm_per_rad: missing, the tendon-driven chain "
            "needs the hood springs (rig=twin)"
        )
    dip, pip, mcp = twin.finger.joint_stiffness_nmm_per_rad.as_tuple()
    base = FingerDynamics.from_config(rig_cfg.finger)
    return SprungChain(
        **{f.name: getattr(base, f.name) for f in dataclasses.fields(FingerDynamics)},
        spring_nm_per_rad=(0.0, mcp * 1e-3, pip * 1e-3, dip * 1e-3),
    )


def perturbed_plant(
    model: FingerDynamics, mass_error: float, rng: np.random.Generator
) -> FingerDynamics:
    """The plant the controller does not know exactly: each link mass scaled by ``1 +- err``."""
    scale = 1.0 + rng.uniform(-mass_error, mass_error, size=len(model.link_masses_kg))
    return dataclasses.replace(
        model,
        link_masses_kg=tuple(
            float(m * s) for m, s in zip(model.link_masses_kg, scale, strict=True)
        ),
    )


@dataclass
class LoopResult:
    """Samples at every control instant up to the end (or the stop) of the run."""

    t_s: FloatArray
    q_rad: FloatArray
    qd_rad_s: FloatArray
    tau_nm: FloatArray
    n_clamped: int
    stopped_reason: str | None


def rk4_step(
    dyn: FingerDynamics, q_rad: FloatArray, qd_rad_s: FloatArray, tau_nm: FloatArray, dt_s: float
) -> tuple[FloatArray, FloatArray]:
    """One classical Runge-Kutta step of the chain under a constant torque (zero-order hold)."""

    def f(q: FloatArray, qd: FloatArray) -> tuple[FloatArray, FloatArray]:
        return qd, dyn.forward_dynamics(q, qd, tau_nm)

    k1q, k1v = f(q_rad, qd_rad_s)
    k2q, k2v = f(q_rad + 0.5 * dt_s * k1q, qd_rad_s + 0.5 * dt_s * k1v)
    k3q, k3v = f(q_rad + 0.5 * dt_s * k2q, qd_rad_s + 0.5 * dt_s * k2v)
    k4q, k4v = f(q_rad + dt_s * k3q, qd_rad_s + dt_s * k3v)
    q_next = q_rad + dt_s / 6.0 * (k1q + 2.0 * k2q + 2.0 * k3q + k4q)
    qd_next = qd_rad_s + dt_s / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return q_next, qd_next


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
