"""LuGre friction between the tactile pad and a grasped object (thesis ch. II eq. 2), numpy only.

:class:`GraspContact` integrates the bristle state ``z' = v - sigma0 |v| z / g(v)`` (Stribeck
``g``) of two pads that may differ, with the object's fall (eq. 3), by a semi-implicit step that
is stable at any fixed step. Units are SI inside; the config gives the Stribeck velocity in
mm/s. The thesis's reduced plant (eqs. 3-6) is :func:`rig.grasp_model.reduced_plant`. See
docs/controllers.md, "Anti-slip grasping and the tactile pad".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.config import LuGreContactConfig
from rig.grasp_model import GRAVITY_M_S2


@dataclass(frozen=True)
class LuGreParams:
    """LuGre parameters in SI units (``sigma*`` in N/m and N s/m, ``v_s`` in m/s)."""

    sigma0: float
    sigma1: float
    sigma2: float
    mu_static: float
    mu_coulomb: float
    stribeck_velocity_m_s: float

    @classmethod
    def from_config(cls, cfg: LuGreContactConfig) -> LuGreParams:
        """Read ``rig.tactile.contact`` (Stribeck velocity given there in mm/s)."""
        return cls(
            sigma0=cfg.sigma0_n_per_m,
            sigma1=cfg.sigma1_n_s_per_m,
            sigma2=cfg.sigma2_n_s_per_m,
            mu_static=cfg.mu_static,
            mu_coulomb=cfg.mu_coulomb,
            stribeck_velocity_m_s=cfg.stribeck_velocity_mm_s * 1e-3,
        )


def friction_limit_n(v_m_s: float, normal_force_n: float, p: LuGreParams) -> float:
    """Stribeck curve ``g(v)``: the friction the contact can carry at sliding speed ``v``, N.

    Examples
    --------
    >>> p = LuGreParams(3000.0, 20.0, 2.0, 1.5, 1.2, 0.002)
    >>> round(friction_limit_n(0.0, 2.0, p), 6), round(friction_limit_n(1.0, 2.0, p), 6)
    (3.0, 2.4)
    """
    s = v_m_s / p.stribeck_velocity_m_s
    mu = p.mu_coulomb + (p.mu_static - p.mu_coulomb) * math.exp(-s * s)
    return max(normal_force_n, 0.0) * mu


def friction_force_n(z_m: float, zdot_m_s: float, v_m_s: float, p: LuGreParams) -> float:
    """Eq. 2: ``F = sigma0 z + sigma1 z' + sigma2 v``, N."""
    return p.sigma0 * z_m + p.sigma1 * zdot_m_s + p.sigma2 * v_m_s


@dataclass
class GraspContact:
    """An object held between two LuGre pads, falling under gravity when it slips.

    State: object velocity ``v`` relative to the jaws (positive downwards, m/s), its slip
    ``s = integral of v`` (m) and the bristle deflection of each pad: ``z_m`` of the pad with
    ``params`` (the tactile sensor's), ``z_other_m`` of the opposite jaw's pad with ``other``
    (``None``: a second pad identical to the first, so ``z_other_m == z_m``). The jaws press
    with ``normal_force_n`` each (one normal force: the jaws squeeze the object between them).

    Examples
    --------
    A 300 g object held with 1.5 N per jaw (limit 2 x 1.5 x 1.5 = 4.5 N > 2.94 N) settles on the
    bristles at ``z = m g / (2 sigma0)`` and does not slide:

    >>> p = LuGreParams(3000.0, 20.0, 2.0, 1.5, 1.2, 0.002)
    >>> c = GraspContact(p)
    >>> for _ in range(3000):
    ...     c.step(1e-3, mass_kg=0.3, normal_force_n=1.5)
    >>> round(c.z_m * 1e3, 2), abs(c.v_m_s) < 1e-6
    (0.49, True)
    """

    params: LuGreParams
    other: LuGreParams | None = None
    z_m: float = 0.0
    z_other_m: float = 0.0
    v_m_s: float = 0.0
    slip_m: float = 0.0
    zdot_m_s: float = 0.0
    #: Friction force of the sensor's pad at the end of the last step, N.
    friction_n: float = 0.0

    def settle(self, mass_kg: float) -> None:
        """Put the object at rest on the bristles: both pads share ``m g`` by their stiffness."""
        other = self.other or self.params
        z = mass_kg * GRAVITY_M_S2 / (self.params.sigma0 + other.sigma0)
        self.z_m = self.z_other_m = z
        self.v_m_s = 0.0

    def step(
        self, dt_s: float, mass_kg: float, normal_force_n: float, extra_force_n: float = 0.0
    ) -> None:
        """Advance by ``dt_s`` under gravity plus ``extra_force_n`` (downwards, N).

        Semi-implicit: with ``c_i = sigma0_i |v_n| / g_i(v_n)`` from the start of the step, each
        bristle update ``z_i1 = (z_i0 + dt v1) / (1 + dt c_i)`` and Newton's law
        ``m (v1 - v0) / dt = m g + F_ext - sum_i (sigma0 z_i1 + sigma1 (z_i1 - z_i0)/dt +
        sigma2 v1)`` are linear in ``v1`` and solved exactly, so the stiff bristle spring and
        damping never make the step unstable.
        """
        v0 = self.v_m_s
        z_other0 = self.z_m if self.other is None else self.z_other_m
        pads = [(self.params, self.z_m), (self.other or self.params, z_other0)]
        coefs = [_pad_coefficients(p, z0, v0, normal_force_n, dt_s) for p, z0 in pads]
        a_sum = sum(c[0] for c in coefs)
        b_sum = sum(c[1] for c in coefs)
        load = mass_kg * GRAVITY_M_S2 + extra_force_n
        v1 = (mass_kg * v0 + dt_s * (load - a_sum)) / (mass_kg + dt_s * b_sum)
        z_new = [r * (z0 + dt_s * v1) for (_, z0), (_, _, r) in zip(pads, coefs, strict=True)]
        z0 = self.z_m
        self.zdot_m_s = (z_new[0] - z0) / dt_s
        self.friction_n = friction_force_n(z_new[0], self.zdot_m_s, v1, self.params)
        self.z_m = z_new[0]
        self.z_other_m = z_new[1]
        self.v_m_s = v1
        self.slip_m += dt_s * v1

    def utilisation(self, normal_force_n: float) -> float:
        """Share of the static friction limit the pads carry now (1: at breakaway)."""
        other = self.other or self.params
        z_other = self.z_m if self.other is None else self.z_other_m
        limit = friction_limit_n(0.0, normal_force_n, self.params) + friction_limit_n(
            0.0, normal_force_n, other
        )
        held = abs(self.params.sigma0 * self.z_m) + abs(other.sigma0 * z_other)
        return held / limit if limit > 0 else math.inf


def _pad_coefficients(
    p: LuGreParams, z0: float, v0: float, normal_force_n: float, dt_s: float
) -> tuple[float, float, float]:
    """One pad's friction at the end of the step as ``A + B v1``, and its relaxation ``r``."""
    g = friction_limit_n(v0, normal_force_n, p)
    # With no normal force the bristle cannot hold anything: relax it completely.
    c = p.sigma0 * abs(v0) / g if g > 1e-12 else 1.0 / dt_s * 1e6
    r = 1.0 / (1.0 + dt_s * c)
    a_coef = p.sigma0 * r * z0 + p.sigma1 * (r - 1.0) * z0 / dt_s
    b_coef = p.sigma0 * r * dt_s + p.sigma1 * r + p.sigma2
    return a_coef, b_coef, r
