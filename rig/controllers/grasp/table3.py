"""The thesis's Table 3 simulation (ch. II 4.1, Fig. 13): MRAC on the reduced plant of eq. 6.

Numpy only. The plant ``x' = a x + b (u - Theta)`` of Table 3 (``rig.gripper.table3``, through
:func:`rig.grasp_model.reduced_plant`), the slip measured exactly and integrated exactly over
each step; :func:`table3_metrics` scores every controller against the same reference model.
See docs/controllers.md,
"Anti-slip grasping and the tactile pad" (MRAC; "What separates a controller from none").
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.controllers.grasp.mrac import MRAC, ReferenceModel
from rig.controllers.grasp.params import mrac_gains
from rig.controllers.safety import CommandLimits, ControlRun, InputWatchdog
from rig.grasp_model import reduced_plant

if TYPE_CHECKING:
    from rig.config import Table3ModelConfig
    from rig.controllers.grasp.anti_slip import StepHook
    from rig.controllers.grasp.params import GraspParams


def run_table3(
    p: GraspParams, model: Table3ModelConfig, on_step: StepHook | None = None
) -> ControlRun:
    """Run ``p.controller`` on the Table 3 plant for ``p.duration_s``; see the module notes."""
    sc = p.table3
    assert sc is not None
    plant = reduced_plant(
        model.sigma0_n_per_m, model.sigma3_n_s_per_m, model.k_n_per_m, model.mu, sc.alpha_n
    )
    limits = CommandLimits(*sc.u_limits_m)
    # The exact measurement never goes stale here; the watchdog runs as it does on the rig.
    dog = InputWatchdog(p.watchdog.timeout_s, p.watchdog.max_invalid)
    dt = p.dt_s
    n = round(p.duration_s / dt) + 1
    every = max(1, round(1.0 / (p.control_hz * dt))) if p.control_hz else 1
    names = ("x_mm", "x_m_mm", "slip_rate_mm_s", "error_mm", "u_mm", "theta_hat_mm", "k_x", "k_i")
    tr = {k: np.full(n, np.nan) for k in names}
    t_arr = np.arange(n) * dt
    x = sc.x0_m
    ctl = (
        MRAC(mrac_gains(p.mrac, p.reference, 0.0), x0=x)
        if p.controller == "mrac" and p.mrac
        else None
    )
    # The same reference model beside every controller (the MRAC's own is the same equations).
    ref = ctl.ref if ctl is not None else ReferenceModel(p.reference.a_m, p.reference.b_m, x)
    u, clamped, n_clamped = 0.0, False, 0
    x_prev = x
    e_ref = 0.0
    # Exact step of x' = a x + b (u - Theta) with u held: x1 = e^{a dt} x0 + (e^{a dt}-1)/a b(u-T).
    ea = math.exp(plant.a * dt)
    gain = (ea - 1.0) / plant.a if plant.a != 0 else dt
    stopped: str | None = None
    k_end = n
    try:
        for k in range(n):
            t = k * dt
            if k % every == 0:
                if on_step is not None:
                    on_step(k, t)
                dog.feed(t, math.isfinite(x))
                reason = dog.check(t)
                if reason is not None:
                    stopped = f"watchdog: {reason}"
                    k_end = k
                    break
                raw = u
                if ctl is not None:
                    raw = ctl.step(x, dt * every, adapt=not clamped)
                else:
                    e_ref = ref.observe(x)
                    ref.advance(dt * every)
                    if (
                        p.slip is not None
                        and p.controller == "slip"
                        and x - x_prev > p.slip.deadband
                    ):
                        # b > 0: closing (smaller u) slows the slip.
                        raw = u - p.slip.gain * (x - x_prev)
                x_prev = x
                u, clamped = limits.clamp(raw)
                n_clamped += clamped
            rate = plant.rate(x, u)
            tr["x_mm"][k] = x * 1e3
            tr["slip_rate_mm_s"][k] = rate * 1e3
            tr["u_mm"][k] = u * 1e3
            # x_m before this step's update pairs with x now (e(t) = x(t) - x_m(t)).
            e_now = ctl.e if ctl is not None else e_ref
            tr["x_m_mm"][k] = (x - e_now) * 1e3
            tr["error_mm"][k] = e_now * 1e3
            if ctl is not None:
                tr["theta_hat_mm"][k] = ctl.theta * 1e3
                tr["k_x"][k] = ctl.k_x
                tr["k_i"][k] = ctl.k_i
            x = ea * x + gain * plant.b * (u - plant.theta)
    except KeyboardInterrupt:
        stopped = "interrupted"
        k_end = k
    t_arr = t_arr[:k_end]
    tr = {name: v[:k_end] for name, v in tr.items()}
    if ctl is None:
        for name in ("theta_hat_mm", "k_x", "k_i"):
            del tr[name]
    metrics = table3_metrics(t_arr, tr, sc.slip_rate_tol_mm_s)
    metrics["theta_true_mm"] = plant.theta * 1e3
    metrics["clamped_commands"] = float(n_clamped)
    extra: dict[str, Any] = {
        "controller": p.controller,
        "scenario": "table3",
        "plant": {"a": plant.a, "b": plant.b, "theta_m": plant.theta},
    }
    return ControlRun(
        name=f"grasp_{p.controller}_table3",
        t_s=t_arr,
        traces=tr,
        metrics=metrics,
        stopped_reason=stopped,
        reference={"x_mm": "x_m_mm"},
        extra=extra,
    )


def settle_time_s(t_s: np.ndarray, rate: np.ndarray, tol: float) -> float:
    """First time after which ``|rate|`` stays below ``tol`` (NaN if it never does).

    Examples
    --------
    >>> t = np.linspace(0.0, 5.0, 501)
    >>> round(settle_time_s(t, np.exp(-2.0 * t), 0.01), 2)
    2.31
    """
    above = np.flatnonzero(np.abs(rate) >= tol)
    if above.size == 0:
        return float(t_s[0]) if t_s.size else math.nan
    last = above[-1]
    return float(t_s[last + 1]) if last + 1 < t_s.size else math.nan


def table3_metrics(t_s: np.ndarray, tr: dict[str, np.ndarray], tol_mm_s: float) -> dict[str, float]:
    """Settling of the slip rate, slip beyond the start, and tracking of the reference ``x_m``.

    ``slip_mm`` is how much further than ``x(0)`` the object slipped (0 if it never did);
    ``drop_time_s`` is NaN: the reduced plant has no breakaway.
    """
    rate = tr["slip_rate_mm_s"]
    out = {
        "settle_time_s": settle_time_s(t_s, rate, tol_mm_s),
        "slip_rate_tol_mm_s": tol_mm_s,
        "final_abs_slip_rate_mm_s": float(abs(rate[-1])) if rate.size else math.nan,
        "final_x_mm": float(tr["x_mm"][-1]) if rate.size else math.nan,
        "slip_mm": float(max(0.0, np.max(tr["x_mm"]) - tr["x_mm"][0])) if rate.size else math.nan,
        "drop_time_s": math.nan,
    }
    if rate.size:
        e = tr["error_mm"]
        settle = out["settle_time_s"]
        late = t_s >= settle if math.isfinite(settle) else np.zeros_like(t_s, dtype=bool)
        out["tracking_rmse_mm"] = float(np.sqrt(np.mean(e**2)))
        out["tracking_max_abs_mm"] = float(np.max(np.abs(e)))
        out["tracking_max_abs_after_settle_mm"] = (
            float(np.max(np.abs(e[late]))) if late.any() else math.nan
        )
        if "theta_hat_mm" in tr:
            out["theta_hat_final_mm"] = float(tr["theta_hat_mm"][-1])
    return out
