"""What two pulling tendons can do for the finger chain: joint torques to tendon tensions.

The joint torque is ``tau = A(q) f`` with the two tensions ``0 <= f <= F_max`` and ``A`` the
Table 6 moment arms in ``q`` order (no abduction tendon); :func:`tendon_tensions` returns the
tensions closest to a torque (least squares inside the bounds) and what is left over. See
docs/controllers.md, "What two tendons can give".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rig.config import FingerConfig, RigConfig
from rig.kinematics import tendon_jacobian_mm_per_rad

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TendonMap:
    """The moment arms of the session's finger and the tension bound (``from_config``)."""

    finger: FingerConfig
    max_tension_n: float

    @classmethod
    def from_config(cls, rig_cfg: RigConfig) -> TendonMap:
        return cls(finger=rig_cfg.finger, max_tension_n=float(rig_cfg.motor.max_tendon_force_n))

    def arms_m(self, q_rad: FloatArray) -> FloatArray:
        """``A(q)`` in m (N m of joint torque per N of tension), ``q`` order (abd, MCP, PIP, DIP).

        ``q_rad`` of shape ``(..., 4)`` gives ``(..., 4, 2)``: column 0 the flexor, 1 the extensor.
        """
        q_deg = np.degrees(np.asarray(q_rad, dtype=np.float64))
        jac = tendon_jacobian_mm_per_rad(
            q_deg[..., 3], q_deg[..., 2], q_deg[..., 1], finger=self.finger
        )
        out = np.zeros((*q_deg.shape[:-1], 4, 2))
        out[..., 1:, 0] = jac[..., 0, ::-1] * 1e-3  # flexor: MCP, PIP, DIP
        out[..., 1:, 1] = -jac[..., 1, ::-1] * 1e-3  # the extensor pulls the other way
        return out


def box_least_squares(
    a: FloatArray, b: FloatArray, lo: float, hi: float
) -> tuple[FloatArray, FloatArray]:
    """``argmin |a x - b|^2`` over ``lo <= x <= hi`` for two unknowns, exactly; ``(x, a x - b)``.

    ``a`` is ``(..., m, 2)`` and ``b`` ``(..., m)`` (a batch of problems). Convex in two
    variables: the optimum is the unconstrained one if it lies in the box, otherwise on an edge
    (one variable at a bound, the other's 1-D optimum clipped); the best candidate is taken.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    gram = np.einsum("...mi,...mj->...ij", a, a)
    rhs = np.einsum("...mi,...m->...i", a, b)
    det = gram[..., 0, 0] * gram[..., 1, 1] - gram[..., 0, 1] ** 2
    safe = np.where(np.abs(det) > 1e-30, det, 1.0)
    inner = np.stack(
        [
            (gram[..., 1, 1] * rhs[..., 0] - gram[..., 0, 1] * rhs[..., 1]) / safe,
            (gram[..., 0, 0] * rhs[..., 1] - gram[..., 0, 1] * rhs[..., 0]) / safe,
        ],
        axis=-1,
    )
    inside = (np.abs(det) > 1e-30) & np.all((inner >= lo) & (inner <= hi), axis=-1)
    candidates = [inner]
    for fixed in (0, 1):
        free = 1 - fixed
        col = a[..., free]
        norm = np.einsum("...m,...m->...", col, col)
        for bound in (lo, hi):
            rest = b - a[..., fixed] * bound
            value = np.einsum("...m,...m->...", col, rest) / np.where(norm > 0, norm, 1.0)
            cand = np.empty_like(inner)
            cand[..., fixed] = bound
            cand[..., free] = np.clip(np.where(norm > 0, value, lo), lo, hi)
            candidates.append(cand)
    stacked = np.stack(candidates)  # (5, ..., 2)
    miss = np.einsum("...mi,k...i->k...m", a, stacked) - b
    cost = np.einsum("k...m,k...m->k...", miss, miss)
    cost[0] = np.where(inside, cost[0], np.inf)
    best = np.argmin(cost, axis=0)
    x = np.take_along_axis(stacked, best[None, ..., None], axis=0)[0]
    return x, np.einsum("...mi,...i->...m", a, x) - b


def tendon_tensions(
    tendons: TendonMap, q_rad: FloatArray, tau_nm: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Tensions (N) closest to producing ``tau_nm`` at ``q_rad`` and the torque left over (N m).

    Batched over leading axes: ``q_rad`` and ``tau_nm`` ``(..., 4)`` give ``(..., 2)`` and
    ``(..., 4)``.
    """
    arms = tendons.arms_m(q_rad)
    return box_least_squares(arms, np.asarray(tau_nm, dtype=np.float64), 0.0, tendons.max_tension_n)


@dataclass(frozen=True)
class TendonReport:
    """Per-step tensions a run's joint torques need, and whether two tendons give them."""

    flexor_n: FloatArray
    extensor_n: FloatArray
    #: ``|A f - tau|`` at each step, N mm (the torque the tendons cannot give).
    residual_nmm: FloatArray
    feasible: FloatArray

    def metrics(self) -> dict[str, float]:
        n = len(self.feasible)
        return {
            "tendon_infeasible_fraction": float(1.0 - self.feasible.mean()) if n else 0.0,
            "tendon_residual_max_nmm": float(self.residual_nmm.max()) if n else 0.0,
            "tendon_residual_rms_nmm": float(np.sqrt(np.mean(self.residual_nmm**2))) if n else 0.0,
            "flexor_max_n": float(self.flexor_n.max()) if n else 0.0,
            "extensor_max_n": float(self.extensor_n.max()) if n else 0.0,
        }

    def traces(self) -> dict[str, FloatArray]:
        return {
            "flexor_n": self.flexor_n,
            "extensor_n": self.extensor_n,
            "tendon_residual_nmm": self.residual_nmm,
        }


def tendon_report(
    tendons: TendonMap, q_rad: FloatArray, tau_nm: FloatArray, tolerance_frac: float
) -> TendonReport:
    """Tensions for each step's joint torque ``tau_nm[k]`` at ``q_rad[k]``.

    A step is feasible when the two tendons, pulling within ``[0, F_max]``, give its torque
    within ``tolerance_frac`` of its size (Euclidean over the four joints).
    """
    f, miss = tendon_tensions(tendons, q_rad, tau_nm)
    residual = np.linalg.norm(miss, axis=-1) * 1e3
    size = np.linalg.norm(np.asarray(tau_nm, dtype=np.float64), axis=-1) * 1e3
    feasible = residual <= tolerance_frac * size + 1e-9
    return TendonReport(f[..., 0], f[..., 1], residual, feasible.astype(float))
