"""Rigid-body dynamics of the 4-joint finger chain (thesis ch. IV eq. 23, appendix A eqs. 36-44).

``M(q) qdd + C(q, qd) qd + N(q) = tau``, numpy only, in SI units, joints in the thesis's order
``q = (abduction, mcp, pip, dip)``; links are uniform solid cylinders. The model the twin's
statics (:mod:`rig.twin.finger`) and the chain controllers (:mod:`rig.controllers.chain`) share,
with the plants built on it: the mass error the controller does not know
(:func:`perturbed_plant`), the hood springs (:class:`SprungChain`), the RK4 step. The model, the
reading of ``theta1`` as abduction and its numbers: docs/controllers.md, "Chain dynamics".
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rig.config import CHAIN_JOINTS, ConfigError, FingerConfig

FloatArray = NDArray[np.float64]

#: Joint names in the order of ``q`` (the thesis's theta1..theta4).
JOINT_NAMES: tuple[str, ...] = CHAIN_JOINTS

#: Joint axes in the reference (straight) pose: abduction about the palm normal, then flexion.
JOINT_AXES = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])

_N = 4
#: ``_BEFORE[k, j]``: joint ``k`` comes strictly before joint ``j`` in the chain.
_BEFORE = np.triu(np.ones((_N, _N), dtype=bool), 1)
#: ``_UPTO[j, i]``: joint ``j`` moves link ``i`` (``j <= i``).
_UPTO = np.triu(np.ones((_N, _N), dtype=bool))


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Broadcast cross product over the last axis (``np.cross`` costs ~10x more on tiny arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _skew(v: FloatArray) -> FloatArray:
    """Cross-product matrices of vectors ``(..., 3)`` -> ``(..., 3, 3)``."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


@dataclass(frozen=True)
class ChainState:
    """Everything about one configuration the dynamics needs, in the base (space) frame.

    Attributes
    ----------
    w
        Joint axes ``(4, 3)``.
    p
        Joint positions ``(4, 3)`` in m.
    c
        Link centres of mass ``(4, 3)`` in m.
    tip
        Fingertip position ``(3,)`` in m.
    rot
        Link orientations ``(4, 3, 3)``.
    inertia
        Link inertia tensors about their centres of mass, in the base frame ``(4, 3, 3)``.
    jv
        ``jv[i]``: linear-velocity Jacobian of the centre of mass of link ``i`` ``(4, 3, 4)``.
    jw
        ``jw[i]``: angular-velocity Jacobian of link ``i`` ``(4, 3, 4)``.
    """

    w: FloatArray
    p: FloatArray
    c: FloatArray
    tip: FloatArray
    rot: FloatArray
    inertia: FloatArray
    jv: FloatArray
    jw: FloatArray


@dataclass(frozen=True)
class FingerDynamics:
    """The 4-link chain's inertial model; methods evaluate eq. 23's terms at a configuration.

    Parameters
    ----------
    link_lengths_m, link_masses_kg
        Per link, base to tip (metacarpal, proximal, middle, distal).
    link_radius_m
        Radius of the uniform solid cylinder every link is modelled as.
    gravity_m_s2
        Gravity vector in the base frame.
    """

    link_lengths_m: tuple[float, float, float, float]
    link_masses_kg: tuple[float, float, float, float]
    link_radius_m: float
    gravity_m_s2: tuple[float, float, float]

    @classmethod
    def from_config(
        cls, finger: FingerConfig, mass_scale: ArrayLike | None = None
    ) -> FingerDynamics:
        """Build from ``rig.finger``; ``mass_scale`` multiplies each link's mass (model error).

        Raises
        ------
        ConfigError
            If the config predates the dynamics fields (``rig.finger.link_masses_g`` ...).
        """
        for key in ("link_masses_g", "link_radius_mm", "gravity_m_s2"):
            if getattr(finger, key) is None:
                raise ConfigError(f"rig.finger.{key}: missing, the finger dynamics need it")
        assert finger.link_masses_g is not None and finger.link_radius_mm is not None
        assert finger.gravity_m_s2 is not None
        scale = np.ones(_N) if mass_scale is None else np.asarray(mass_scale, dtype=np.float64)
        masses = np.asarray(finger.link_masses_g.as_tuple()) * 1e-3 * scale
        return cls(
            link_lengths_m=tuple(float(v) * 1e-3 for v in finger.link_lengths_mm.as_tuple()),
            link_masses_kg=tuple(float(v) for v in masses),
            link_radius_m=float(finger.link_radius_mm) * 1e-3,
            gravity_m_s2=tuple(float(v) for v in finger.gravity_m_s2),
        )

    # ----------------------------------------------------------------------------------------
    # Kinematics of the chain

    @functools.cached_property
    def _body_inertia(self) -> FloatArray:
        """Cylinder inertias about the centre of mass, long axis x: ``(4, 3, 3)``."""
        m = np.asarray(self.link_masses_kg)
        length = np.asarray(self.link_lengths_m)
        r = self.link_radius_m
        out = np.zeros((_N, 3, 3))
        out[:, 0, 0] = 0.5 * m * r**2
        out[:, 1, 1] = out[:, 2, 2] = m * (3.0 * r**2 + length**2) / 12.0
        return out

    def chain_state(self, q_rad: ArrayLike) -> ChainState:
        """Positions, orientations and Jacobians at ``q_rad`` (shape ``(4,)``).

        The last configuration's state is kept: a controller asks for M, J, Jdot and the tip
        at the same ``q`` several times per cycle.
        """
        q = np.asarray(q_rad, dtype=np.float64)
        if q.shape != (_N,):
            raise ValueError(f"q_rad: expected shape (4,) (abd, mcp, pip, dip), got {q.shape}")
        key = q.tobytes()
        cached = self.__dict__.get("_last_state")
        if cached is not None and cached[0] == key:
            return cached[1]
        state = self._chain_state(q)
        # A frozen dataclass: the cache bypasses __setattr__, as functools.cached_property does.
        self.__dict__["_last_state"] = (key, state)
        return state

    def _chain_state(self, q: FloatArray) -> ChainState:
        # The PoE of eq. 20 in closed form for this chain: abduction Rz(q0), then three
        # parallel flexion axes, so link i is oriented Rz(q0) Ry(q1 + ... + qi).
        length = np.asarray(self.link_lengths_m)
        ca, sa = np.cos(q[0]), np.sin(q[0])
        rz = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
        phi = np.concatenate([[0.0], np.cumsum(q[1:])])
        cp, sp = np.cos(phi), np.sin(phi)
        ry = np.zeros((_N, 3, 3))
        ry[:, 0, 0], ry[:, 0, 2], ry[:, 1, 1] = cp, sp, 1.0
        ry[:, 2, 0], ry[:, 2, 2] = -sp, cp
        rot = rz @ ry
        w = np.empty((_N, 3))
        w[0] = (0.0, 0.0, 1.0)
        w[1:] = rz[:, 1]
        ends = np.cumsum(rot[:, :, 0] * length[:, None], axis=0)  # far end of each link
        p = np.vstack([np.zeros((1, 3)), ends[:-1]])
        c = p + 0.5 * rot[:, :, 0] * length[:, None]
        p_joint = ends[-1]
        inertia = rot @ self._body_inertia @ np.swapaxes(rot, -1, -2)
        # jv[i, :, j] = w_j x (c_i - p_j) for j <= i, else 0.
        lever = c[:, None, :] - p[None, :, :]  # (i, j, 3)
        cols = _cross(w[None], lever)  # (i, j, 3)
        cols = np.where(_UPTO.T[:, :, None], cols, 0.0)
        jv = np.swapaxes(cols, 1, 2)  # (i, 3, j)
        jw = np.where(_UPTO.T[:, None, :], w.T[None, :, :], 0.0)  # (i, 3, j)
        return ChainState(w=w, p=p, c=c, tip=p_joint, rot=rot, inertia=inertia, jv=jv, jw=jw)

    def tip_position(self, q_rad: ArrayLike) -> FloatArray:
        """Fingertip position in m, shape ``(3,)``."""
        return self.chain_state(q_rad).tip

    def tip_jacobian(self, q_rad: ArrayLike) -> FloatArray:
        """``d tip / d q``, shape ``(3, 4)``: column ``j`` is ``w_j x (tip - p_j)``."""
        s = self.chain_state(q_rad)
        return _cross(s.w, s.tip[None, :] - s.p).T

    def tip_jacobian_dot_qd(self, q_rad: ArrayLike, qd_rad_s: ArrayLike) -> FloatArray:
        """``Jdot(q, qd) qd``, the velocity-product part of the tip acceleration, ``(3,)``."""
        s = self.chain_state(q_rad)
        qd = np.asarray(qd_rad_s, dtype=np.float64)
        # d/dt [w_j x (tip - p_j)] = wdot_j x (tip - p_j) + w_j x (tipdot - pdot_j), where axis j
        # and point p_j ride on link j-1, which turns at omega_{j-1} = sum_{k<j} w_k qd_k.
        spin = s.w * qd[:, None]  # (k, 3)
        omega_before = np.cumsum(spin, axis=0) - spin  # (j, 3)
        wdot = _cross(omega_before, s.w)
        tip_vel = _cross(s.w, s.tip - s.p).T @ qd
        # pdot_j = sum_{k<j} (w_k qd_k) x (p_j - p_k)
        pdot = np.einsum(
            "kj,kja->ja", _BEFORE, _cross(spin[:, None, :], s.p[None, :, :] - s.p[:, None, :])
        )
        cols_dot = _cross(wdot, s.tip - s.p) + _cross(s.w, tip_vel[None, :] - pdot)
        return cols_dot.T @ qd

    # ----------------------------------------------------------------------------------------
    # Equation of motion terms

    def mass_matrix(self, q_rad: ArrayLike) -> FloatArray:
        """``M(q)`` (eq. 38), symmetric positive definite, shape ``(4, 4)`` in kg m^2."""
        return self._mass_matrix(self.chain_state(q_rad))

    def _mass_matrix(self, s: ChainState) -> FloatArray:
        m = np.asarray(self.link_masses_kg)
        lin = np.einsum("i,iaj,iak->jk", m, s.jv, s.jv)
        ang = np.einsum("iaj,iab,ibk->jk", s.jw, s.inertia, s.jw)
        return lin + ang

    def mass_matrix_derivatives(self, q_rad: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``M(q)`` and ``dM[k] = dM/dq_k`` (analytic), shapes ``(4, 4)`` and ``(4, 4, 4)``."""
        s = self.chain_state(q_rad)
        return self._mass_matrix(s), self._mass_matrix_derivatives(s)

    def _mass_matrix_derivatives(self, s: ChainState) -> FloatArray:
        m = np.asarray(self.link_masses_kg)
        # d w_j / d q_k = w_k x w_j (k < j); d p_j / d q_k = w_k x (p_j - p_k) (k < j);
        # d c_i / d q_k = w_k x (c_i - p_k) (k <= i).
        dw = np.where(_BEFORE[:, :, None], _cross(s.w[:, None, :], s.w[None, :, :]), 0.0)
        dp = np.where(
            _BEFORE[:, :, None], _cross(s.w[:, None, :], s.p[None, :, :] - s.p[:, None, :]), 0.0
        )  # (k, j, 3)
        dc = np.where(
            _UPTO[:, :, None], _cross(s.w[:, None, :], s.c[None, :, :] - s.p[:, None, :]), 0.0
        )  # (k, i, 3)
        lever = s.c[None, :, None, :] - s.p[None, None, :, :]  # (1, i, j, 3)
        dlever = dc[:, :, None, :] - dp[:, None, :, :]  # (k, i, j, 3)
        d_cols = _cross(dw[:, None, :, :], lever) + _cross(s.w[None, None, :, :], dlever)
        d_cols = np.where(_UPTO.T[None, :, :, None], d_cols, 0.0)  # (k, i, j, 3)
        djv = np.swapaxes(d_cols, 2, 3)  # (k, i, 3, j)
        djw = np.where(_UPTO.T[None, :, None, :], np.swapaxes(dw, 1, 2)[:, None, :, :], 0.0)
        wk = _skew(s.w)  # (k, 3, 3)
        dinertia = np.einsum("kab,ibc->kiac", wk, s.inertia) - np.einsum(
            "iab,kbc->kiac", s.inertia, wk
        )
        dinertia = np.where(_UPTO[:, :, None, None], dinertia, 0.0)  # (k, i, 3, 3)
        lin = np.einsum("i,kiaj,iab->kjb", m, djv, s.jv)
        ang = np.einsum("kiaj,iab,ibl->kjl", djw, s.inertia, s.jw)
        mid = np.einsum("iaj,kiab,ibl->kjl", s.jw, dinertia, s.jw)
        return lin + np.swapaxes(lin, 1, 2) + ang + np.swapaxes(ang, 1, 2) + mid

    def coriolis_matrix(self, q_rad: ArrayLike, qd_rad_s: ArrayLike) -> FloatArray:
        """``C(q, qd)`` from the Christoffel symbols (eq. 44), shape ``(4, 4)``.

        With this choice ``Mdot - 2C`` is skew-symmetric.
        """
        _, dm = self.mass_matrix_derivatives(q_rad)
        return _christoffel_c(dm, np.asarray(qd_rad_s, dtype=np.float64))

    def gravity_torque(self, q_rad: ArrayLike) -> FloatArray:
        """``N(q) = dV/dq`` in N m, shape ``(4,)``."""
        return self._gravity(self.chain_state(q_rad))

    def _gravity(self, s: ChainState) -> FloatArray:
        m = np.asarray(self.link_masses_kg)
        g = np.asarray(self.gravity_m_s2)
        return -np.einsum("i,iaj,a->j", m, s.jv, g)

    def potential_energy(self, q_rad: ArrayLike) -> float:
        """``V(q) = -sum_i m_i g . c_i`` in J (zero at the base height)."""
        s = self.chain_state(q_rad)
        return float(-np.asarray(self.link_masses_kg) @ (s.c @ np.asarray(self.gravity_m_s2)))

    def kinetic_energy(self, q_rad: ArrayLike, qd_rad_s: ArrayLike) -> float:
        """``qd^T M qd / 2`` in J."""
        qd = np.asarray(qd_rad_s, dtype=np.float64)
        return float(0.5 * qd @ self.mass_matrix(q_rad) @ qd)

    def terms(
        self, q_rad: ArrayLike, qd_rad_s: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(M, C qd, N)`` at one state, sharing one kinematic evaluation.

        ``C qd`` comes from :meth:`velocity_product`, which needs no ``dM/dq`` and agrees with
        ``coriolis_matrix(q, qd) @ qd`` (the tests check both derivations against each other).
        """
        s = self.chain_state(q_rad)
        qd = np.asarray(qd_rad_s, dtype=np.float64)
        return self._mass_matrix(s), self._velocity_product(s, qd), self._gravity(s)

    def velocity_product(self, q_rad: ArrayLike, qd_rad_s: ArrayLike) -> FloatArray:
        """``C(q, qd) qd``, the Coriolis and centrifugal torques, in N m, shape ``(4,)``."""
        return self._velocity_product(self.chain_state(q_rad), np.asarray(qd_rad_s, float))

    def _velocity_product(self, s: ChainState, qd: FloatArray) -> FloatArray:
        # The Newton-Euler forward pass with qdd = 0: the velocity-product accelerations of
        # each link, whose generalised force sum_i Jv_i^T m_i a_i + Jw_i^T (I_i alpha_i +
        # w_i x I_i w_i) is C qd.
        m = np.asarray(self.link_masses_kg)
        spin = s.w * qd[:, None]  # each joint's contribution to the angular velocity
        omega = np.cumsum(spin, axis=0)  # of link i
        alpha = np.cumsum(_cross(omega - spin, spin), axis=0)  # Jwdot_i qd
        link = 2.0 * (s.c - s.p)  # link vectors (centres of mass sit mid-link)
        i_omega = np.einsum("iab,ib->ia", s.inertia, omega)
        # One call for the three cross products that share a left factor.
        crossed = _cross(
            np.concatenate([alpha, omega, omega]), np.concatenate([link, link, i_omega])
        )
        a_link = crossed[:_N] + _cross(omega, crossed[_N : 2 * _N])  # across each whole link
        a_joint = np.cumsum(a_link, axis=0) - a_link  # at each joint point
        a_com = a_joint + 0.5 * a_link
        moment = np.einsum("iab,ib->ia", s.inertia, alpha) + crossed[2 * _N :]
        return np.einsum("iaj,ia->j", s.jv, m[:, None] * a_com) + np.einsum(
            "iaj,ia->j", s.jw, moment
        )

    def forward_dynamics(
        self, q_rad: ArrayLike, qd_rad_s: ArrayLike, tau_nm: ArrayLike
    ) -> FloatArray:
        """Joint accelerations ``M^-1 (tau - C qd - N)`` in rad/s^2."""
        m, cqd, n = self.terms(q_rad, qd_rad_s)
        return np.linalg.solve(m, np.asarray(tau_nm, dtype=np.float64) - cqd - n)

    def inverse_dynamics(
        self, q_rad: ArrayLike, qd_rad_s: ArrayLike, qdd_rad_s2: ArrayLike
    ) -> FloatArray:
        """Joint torques ``M qdd + C qd + N`` in N m."""
        m, cqd, n = self.terms(q_rad, qd_rad_s)
        return m @ np.asarray(qdd_rad_s2, dtype=np.float64) + cqd + n


def _christoffel_c(dm: FloatArray, qd: FloatArray) -> FloatArray:
    """``C_ij = 1/2 sum_k (dM_ij/dq_k + dM_ik/dq_j - dM_kj/dq_i) qd_k`` with ``dm[k] = dM/dq_k``."""
    term1 = np.einsum("kij,k->ij", dm, qd)
    term2 = np.einsum("jik,k->ij", dm, qd)
    term3 = np.einsum("ikj,k->ij", dm, qd)
    return 0.5 * (term1 + term2 - term3)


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
