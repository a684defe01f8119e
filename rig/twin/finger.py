"""Finger statics: joint springs against two elastic tendons, with sheath friction and a tip load.

The underactuated finger settles where the spring torques balance the tendon torques through
the Table 6 moment arms (eq. 32), with the fibre's ``E(F)``, capstan sheath friction (the tendon
stuck inside the capstan band) and the links' weight from the parameters the chain dynamics use
(:class:`rig.dynamics.FingerDynamics`). The equation and its terms: docs/twin.md, "The
finger's statics".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.config import FingerConfig
from rig.dynamics import FingerDynamics
from rig.fibre import FibreTendon
from rig.kinematics import forward_kinematics, tendon_excursions, tendon_jacobian_mm_per_rad
from rig.twin.config import TwinFriction


@dataclass
class FingerState:
    """Solved statics at one instant (angles DIP, PIP, MCP in radians; tensions in N)."""

    theta_rad: np.ndarray
    flexor_n: float
    extensor_n: float
    #: Tension where the tendons act on the joints (after sheath friction), N.
    flexor_joint_n: float
    extensor_joint_n: float
    #: Elongation of each tendon, mm (>= 0; zero when slack).
    flexor_stretch_mm: float
    extensor_stretch_mm: float


@dataclass(frozen=True)
class PadSpring:
    """The fingertip pad between the stage and the tip (:meth:`FingerStatics.solve_press`)."""

    #: Pad law ``F = stiffness * c ** exponent`` (N, compression ``c`` in mm).
    stiffness: float
    exponent: float
    #: Stage travel beyond first contact along ``direction_xz``, mm.
    travel_mm: float
    #: Where the tip met the surface (the unloaded tip), base frame x-z, mm.
    origin_xz_mm: tuple[float, float]
    #: Unit press direction (the stage's motion, the force on the tip), base frame x-z.
    direction_xz: tuple[float, float]


class FingerStatics:
    """Equilibrium of the finger for given tendon travels and tip force.

    Parameters
    ----------
    finger
        The session's finger geometry (Table 6 possibly perturbed per session).
    stiffness_nmm_per_rad
        Joint spring stiffness, DIP, PIP, MCP.
    pretension_n
        Tension of both tendons at the rest pose, N.
    newton_iterations
        Newton steps per solve.
    gravity
        Whether the links' weight loads the joints (``rig.twin.finger.gravity_enabled``); it
        needs ``finger.link_masses_g`` and ``finger.gravity_m_s2``.
    """

    def __init__(
        self,
        finger: FingerConfig,
        stiffness_nmm_per_rad: np.ndarray,
        pretension_n: float,
        newton_iterations: int,
        gravity: bool = True,
    ) -> None:
        g = finger.tendon
        self.a = np.asarray(g.a_mm.as_tuple())
        self.b = np.asarray(g.b_mm.as_tuple())
        self.phi = np.radians(np.asarray(g.phi_deg.as_tuple()))
        self.r = np.asarray(g.r_mm.as_tuple())
        self.ab = self.a * self.b
        self.a2b2 = self.a**2 + self.b**2
        self.d0 = np.sqrt(self.a2b2 - 2 * self.ab * np.cos(self.phi))
        self.k = np.asarray(stiffness_nmm_per_rad, dtype=np.float64)
        if finger.fibre is None:
            raise ValueError("rig.finger.fibre: missing, the tendons' elasticity needs it")
        self.fibre = FibreTendon(finger.fibre)
        self.pretension_n = float(pretension_n)
        self.pre_stretch_mm = self.fibre.stretch_mm(self.pretension_n)
        # A slack tendon enters the Newton Hessian with its stiffness as it goes taut: without it
        # the steps can swing between flexor-slack and extensor-slack poses around an
        # equilibrium where both are taut (the tendons soften with force, ``E(F)``).
        self._k_slack = self.fibre.stiffness_n_per_mm(1e-9)
        stops = np.radians(np.asarray(finger.hard_stops_deg.as_array_like(), dtype=np.float64))
        self.lo, self.hi = stops[:, 0], stops[:, 1]
        self.lengths = finger.link_lengths_mm.as_tuple()
        self.iterations = newton_iterations
        self._k, self._r = [float(v) for v in self.k], [float(v) for v in self.r]
        self._lo, self._hi = [float(v) for v in self.lo], [float(v) for v in self.hi]
        self._phi, self._ab = [float(v) for v in self.phi], [float(v) for v in self.ab]
        self._a2b2, self._d0 = [float(v) for v in self.a2b2], [float(v) for v in self.d0]
        self._finger = finger
        self.gravity = bool(gravity)
        # Weights (N) of the proximal, middle and distal links in the flexion plane (the
        # metacarpal does not move); a lever in mm then gives N mm.
        if self.gravity:
            dyn = FingerDynamics.from_config(finger)
            gx, _, gz = dyn.gravity_m_s2
            self._grav_x = [m * gx for m in dyn.link_masses_kg[1:]]
            self._grav_z = [m * gz for m in dyn.link_masses_kg[1:]]
        # Cross-check the inlined geometry once against the shared kinematics module.
        probe = np.radians([20.0, 30.0, 40.0])
        lf, le, jf = self._tendon(probe)
        ref_f, ref_e = tendon_excursions(*np.degrees(probe), finger=finger)
        ref_j = tendon_jacobian_mm_per_rad(*np.degrees(probe), finger=finger)
        assert abs(lf - ref_f) < 1e-9 and abs(le - ref_e) < 1e-9
        assert np.allclose(jf, ref_j[0]) and np.allclose(self.r, ref_j[1])
        ref_p = forward_kinematics(*np.degrees(probe), finger=finger).stacked()
        assert np.allclose(self.points_mm(probe), ref_p, atol=1e-9)
        if self.gravity:
            q = np.r_[0.0, probe[::-1]]  # the dynamics' order: abduction, MCP, PIP, DIP
            ref_g = -1e3 * dyn.gravity_torque(q)[:0:-1]  # N m -> N mm, DIP-first, as a load
            assert np.allclose(self.gravity_torque_nmm(probe), ref_g, atol=1e-9)

    def _tendon(self, th: np.ndarray) -> tuple[float, float, np.ndarray]:
        """Flexor take-up, extensor release (mm) and flexor moment arms (mm/rad) at ``th``."""
        arg = self.phi - th
        d = np.sqrt(self.a2b2 - 2 * self.ab * np.cos(arg))
        return float(np.sum(self.d0 - d)), float(np.dot(self.r, th)), self.ab * np.sin(arg) / d

    def points_mm(self, th: np.ndarray) -> np.ndarray:
        """Base, MCP, PIP, DIP and tip positions ``(5, 3)`` in the base frame, mm.

        The planar closed form of :func:`rig.kinematics.forward_kinematics` (checked against it
        at construction), cheap enough to call at every step and every camera frame.
        """
        l0, l1, l2, l3 = self.lengths
        a_mcp = float(th[2])
        a_pip = a_mcp + float(th[1])
        a_dip = a_pip + float(th[0])
        x1, z1 = l0, 0.0
        x2, z2 = x1 + l1 * math.cos(a_mcp), z1 - l1 * math.sin(a_mcp)
        x3, z3 = x2 + l2 * math.cos(a_pip), z2 - l2 * math.sin(a_pip)
        x4, z4 = x3 + l3 * math.cos(a_dip), z3 - l3 * math.sin(a_dip)
        return np.array(
            [[0.0, 0.0, 0.0], [x1, 0.0, z1], [x2, 0.0, z2], [x3, 0.0, z3], [x4, 0.0, z4]]
        )

    def _tendon_scalar(self, th: list[float]) -> tuple[float, float, list[float]]:
        """:meth:`_tendon` on plain floats (the solver's inner loop)."""
        lf = le = 0.0
        jf = [0.0, 0.0, 0.0]
        for j in range(3):
            arg = self._phi[j] - th[j]
            d = math.sqrt(self._a2b2[j] - 2.0 * self._ab[j] * math.cos(arg))
            lf += self._d0[j] - d
            le += self._r[j] * th[j]
            jf[j] = self._ab[j] * math.sin(arg) / d
        return lf, le, jf

    def _gravity_scalar(self, th: list[float]) -> tuple[list[float], list[float]]:
        """Joint torques of the links' weight (flexion positive, N mm) and its stiffness.

        ``tau_j = sum_i (d_z W_x - d_x W_z)`` over the links joint ``j`` carries, ``d`` from the
        joint to the link's centre of mass (mid-link) and ``W`` its weight. The Hessian of the
        potential, ``d(-tau_g)_j / d theta_k``, depends only on the more distal of ``j`` and
        ``k``: ``h[min(j, k)]`` in the DIP-first order, returned as ``h``.
        """
        if not self.gravity:
            return [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        _, l1, l2, l3 = self.lengths
        a_mcp = th[2]
        a_pip = a_mcp + th[1]
        a_dip = a_pip + th[0]
        # Link vectors (x, z) of the proximal, middle and distal phalanges.
        v = (
            (l1 * math.cos(a_mcp), -l1 * math.sin(a_mcp)),
            (l2 * math.cos(a_pip), -l2 * math.sin(a_pip)),
            (l3 * math.cos(a_dip), -l3 * math.sin(a_dip)),
        )
        wx, wz = self._grav_x, self._grav_z
        tau = [0.0, 0.0, 0.0]
        h = [0.0, 0.0, 0.0]
        # From the tip back: moving the pivot one joint towards the base adds that joint's link
        # vector to the lever of every weight carried so far; the new link's weight acts at its
        # middle. So tau_j = tau_(j-1) + (W_carried + W_link / 2) x v_link, and h likewise.
        cx = cz = t = hh = 0.0
        for j, link in ((0, 2), (1, 1), (2, 0)):
            dx, dz = v[link]
            fx, fz = cx + 0.5 * wx[link], cz + 0.5 * wz[link]
            t += fx * dz - fz * dx
            hh += fx * dx + fz * dz
            tau[j], h[j] = t, hh
            cx += wx[link]
            cz += wz[link]
        return tau, h

    def gravity_torque_nmm(self, th: np.ndarray) -> np.ndarray:
        """Joint torques of the links' weight at ``th`` (DIP, PIP, MCP; flexion positive), N mm."""
        return np.asarray(self._gravity_scalar([float(v) for v in th])[0])

    def tip_torque(self, th: np.ndarray, force_xz_n: tuple[float, float]) -> np.ndarray:
        """Joint torques (flexion positive, N mm) of a force ``(F_x, F_z)`` on the tip.

        Planar form of ``J_tip^T F``: ``tau_j = d_z F_x - d_x F_z`` with ``d`` from joint ``j``
        to the tip (flexion rotates +x towards -z, see :mod:`rig.kinematics`).
        """
        fx, fz = force_xz_n
        if fx == 0.0 and fz == 0.0:
            return np.zeros(3)
        p = self.points_mm(th)
        d = p[4] - p[[3, 2, 1]]  # from the DIP, PIP and MCP joints to the tip
        return d[:, 2] * fx - d[:, 0] * fz

    def solve(
        self,
        flexor_mm: float,
        extensor_mm: float,
        theta0_rad: np.ndarray,
        gain_flexor: float = 1.0,
        gain_extensor: float = 1.0,
        tip_force_xz_n: tuple[float, float] = (0.0, 0.0),
    ) -> FingerState:
        """Joint angles in equilibrium for tendon travels from rest, warm-started at ``theta0``.

        Parameters
        ----------
        flexor_mm, extensor_mm
            Flexor taken up and extensor released by the motors since the rest pose, mm.
        theta0_rad
            Starting guess (the previous solution).
        gain_flexor, gain_extensor
            Capstan ratio of joint-side to motor-side tension of each tendon.
        tip_force_xz_n
            Contact force on the fingertip in the base frame, N.
        """
        tension, stiffness = self.fibre.tension_n, self.fibre.stiffness_n_per_mm
        pre = self.pre_stretch_mm
        # Plain floats: for three joints this is several times faster than small numpy arrays.
        k, r, lo, hi = self._k, self._r, self._lo, self._hi
        th = [min(max(float(v), lo[j]), hi[j]) for j, v in enumerate(theta0_rad)]
        has_tip = tip_force_xz_n[0] != 0.0 or tip_force_xz_n[1] != 0.0
        for _ in range(self.iterations):
            lf, le, jf = self._tendon_scalar(th)
            ef = flexor_mm + pre - lf
            ee = pre + le - extensor_mm
            ff, fe = tension(ef), tension(ee)
            tau = self.tip_torque(np.asarray(th), tip_force_xz_n) if has_tip else (0.0, 0.0, 0.0)
            tau_g, grav_h = self._gravity_scalar(th)
            cf = gain_flexor * (stiffness(ef) if ef > 0 else self._k_slack)
            ce = gain_extensor * (stiffness(ee) if ee > 0 else self._k_slack)
            resid = [
                k[j] * th[j]
                - gain_flexor * ff * jf[j]
                + gain_extensor * fe * r[j]
                - tau[j]
                - tau_g[j]
                for j in range(3)
            ]
            if self._newton_step(th, resid, cf, jf, ce, grav_h):
                break
        return self._state(th, flexor_mm, extensor_mm, gain_flexor, gain_extensor)

    def _newton_step(
        self,
        th: list[float],
        resid: list[float],
        cf: float,
        jf: list[float],
        ce: float,
        grav_h: list[float],
        pad: tuple[float, list[float]] | None = None,
    ) -> bool:
        """One Gauss-Newton step of the joint balance on ``th`` in place (the joints' springs,
        each taut tendon's stiffness, the weight's ``grav_h`` (:meth:`_gravity_scalar`) and,
        with ``pad = (k_pad, arms)``, the pad's); True when done (every joint held by its stop,
        or a step under 1e-10 rad)."""
        k, r, lo, hi = self._k, self._r, self._lo, self._hi
        # Joints on a stop that the residual pushes further into it stay there.
        free = [
            j
            for j in range(3)
            if not ((th[j] <= lo[j] and resid[j] > 0) or (th[j] >= hi[j] and resid[j] < 0))
        ]
        if not free:
            return True
        if pad is None:
            hess = [
                [
                    (k[i] if i == j else 0.0)
                    + cf * jf[i] * jf[j]
                    + ce * r[i] * r[j]
                    + grav_h[min(i, j)]
                    for j in free
                ]
                for i in free
            ]
        else:
            k_pad, arms = pad
            hess = [
                [
                    (k[i] if i == j else 0.0)
                    + cf * jf[i] * jf[j]
                    + ce * r[i] * r[j]
                    + grav_h[min(i, j)]
                    + k_pad * arms[i] * arms[j]
                    for j in free
                ]
                for i in free
            ]
        step = _solve_spd(hess, [-resid[i] for i in free])
        # A joint on a stop whose step leaves the range is held there and the step re-solved
        # without it (a projected step would otherwise stall with the others' steps computed
        # as if it could move).
        held = [
            i
            for i, dj in zip(free, step, strict=True)
            if (th[i] <= lo[i] and dj < 0) or (th[i] >= hi[i] and dj > 0)
        ]
        if held:
            keep = [n for n, i in enumerate(free) if i not in held]
            if not keep:
                return True
            free = [free[n] for n in keep]
            hess = [[hess[a][b] for b in keep] for a in keep]
            step = _solve_spd(hess, [-resid[i] for i in free])
        biggest = 0.0
        for i, dj in zip(free, step, strict=True):
            th[i] = min(max(th[i] + dj, lo[i]), hi[i])
            biggest = max(biggest, abs(dj))
        return biggest < 1e-10

    def _state(
        self, th: list[float], flexor_mm: float, extensor_mm: float, gf: float, ge: float
    ) -> FingerState:
        """The finger at joint angles ``th``: tendon tensions and stretches from the travels."""
        pre = self.pre_stretch_mm
        lf, le, _ = self._tendon_scalar(th)
        sf = max(flexor_mm + pre - lf, 0.0)
        se = max(pre + le - extensor_mm, 0.0)
        ff, fe = self.fibre.tension_n(sf), self.fibre.tension_n(se)
        return FingerState(
            theta_rad=np.asarray(th),
            flexor_n=ff,
            extensor_n=fe,
            flexor_joint_n=gf * ff,
            extensor_joint_n=ge * fe,
            flexor_stretch_mm=sf,
            extensor_stretch_mm=se,
        )

    def _tip_scalar(
        self, th: list[float], ux: float, uz: float
    ) -> tuple[float, float, list[float]]:
        """Tip ``(x, z)`` (mm) and each joint's arm ``dp_tip/dtheta_j . u`` (mm/rad), plain floats.

        The arm is also the joint torque of a unit force along ``u`` (``J_tip^T u``, the form of
        :meth:`tip_torque`).
        """
        l0, l1, l2, l3 = self.lengths
        a_mcp = th[2]
        a_pip = a_mcp + th[1]
        a_dip = a_pip + th[0]
        s1x, s1z = l1 * math.cos(a_mcp), -l1 * math.sin(a_mcp)
        s2x, s2z = l2 * math.cos(a_pip), -l2 * math.sin(a_pip)
        s3x, s3z = l3 * math.cos(a_dip), -l3 * math.sin(a_dip)
        d = ((s3x, s3z), (s2x + s3x, s2z + s3z), (s1x + s2x + s3x, s1z + s2z + s3z))
        arms = [dz * ux - dx * uz for dx, dz in d]
        return l0 + d[2][0], d[2][1], arms

    def solve_press(
        self,
        flexor_mm: float,
        extensor_mm: float,
        theta0_rad: np.ndarray,
        gains: tuple[float, float],
        pad: PadSpring,
        iterations: int,
    ) -> tuple[FingerState, float, float]:
        """Equilibrium of the finger pressed by a stage through the fingertip pad.

        The pad is a spring between the stage and the tip: compressed by the stage travel minus
        the tip's displacement along the press direction, it pushes with ``F = k c ** n`` along
        that direction, so ``J_tip^T F`` enters the joint balance of :meth:`solve` and the pad's
        stiffness its Hessian (Gauss-Newton: the finger and the pad in one solve, the pad law
        holding at every iterate). Returns the state, the pad force (N) and its compression (mm).
        """
        tension, stiffness = self.fibre.tension_n, self.fibre.stiffness_n_per_mm
        pre = self.pre_stretch_mm
        gf, ge = gains
        k, r, lo, hi = self._k, self._r, self._lo, self._hi
        ux, uz = pad.direction_xz
        x0, z0 = pad.origin_xz_mm
        th = [min(max(float(v), lo[j]), hi[j]) for j, v in enumerate(theta0_rad)]

        def pad_at(th: list[float]) -> tuple[float, float, float, list[float]]:
            tx, tz, arms = self._tip_scalar(th, ux, uz)
            comp = pad.travel_mm - ((tx - x0) * ux + (tz - z0) * uz)
            if comp <= 0.0:
                return 0.0, 0.0, comp, arms
            force = pad.stiffness * comp**pad.exponent
            return force, pad.exponent * force / comp, comp, arms

        for _ in range(iterations):
            lf, le, jf = self._tendon_scalar(th)
            ef = flexor_mm + pre - lf
            ee = pre + le - extensor_mm
            ff, fe = tension(ef), tension(ee)
            force, k_pad, _, arms = pad_at(th)
            tau_g, grav_h = self._gravity_scalar(th)
            cf = gf * (stiffness(ef) if ef > 0 else self._k_slack)
            ce = ge * (stiffness(ee) if ee > 0 else self._k_slack)
            resid = [
                k[j] * th[j] - gf * ff * jf[j] + ge * fe * r[j] - force * arms[j] - tau_g[j]
                for j in range(3)
            ]
            if self._newton_step(th, resid, cf, jf, ce, grav_h, (k_pad, arms)):
                break
        force, _, comp, _ = pad_at(th)
        return self._state(th, flexor_mm, extensor_mm, gf, ge), force, max(comp, 0.0)

    def residual_nmm(
        self,
        state: FingerState,
        flexor_mm: float,
        extensor_mm: float,
        gain_flexor: float = 1.0,
        gain_extensor: float = 1.0,
        tip_force_xz_n: tuple[float, float] = (0.0, 0.0),
    ) -> np.ndarray:
        """Joint torque imbalance of ``state``, N mm: ``K theta - tau_tendons - J_tip^T F - tau_g``.

        Zero at an equilibrium for a joint off its stops; a joint held by a stop keeps the
        imbalance the stop takes (positive at the lower stop, negative at the upper one).
        """
        th = state.theta_rad
        passive = self.passive_torque_nmm(th, flexor_mm, extensor_mm, gain_flexor, gain_extensor)
        return -passive - self.tip_torque(th, tip_force_xz_n) - self.gravity_torque_nmm(th)

    def passive_torque_nmm(
        self,
        th: np.ndarray,
        flexor_mm: float,
        extensor_mm: float,
        gain_flexor: float = 1.0,
        gain_extensor: float = 1.0,
    ) -> np.ndarray:
        """Joint torques of the tendons and the hood springs at ``th``, N mm (flexion positive).

        ``g_f f_f J_f - g_e f_e J_e - K theta`` with the tensions the travels give at ``th``:
        what a torque-driven chain (:class:`rig.dynamics.FingerDynamics`)
        feels from the finger's elastic parts, the weight and the tip load left out.
        """
        th = np.asarray(th, dtype=np.float64)
        lf, le, jf = self._tendon(th)
        ff = self.fibre.tension_n(flexor_mm + self.pre_stretch_mm - lf)
        fe = self.fibre.tension_n(self.pre_stretch_mm + le - extensor_mm)
        return gain_flexor * ff * jf - gain_extensor * fe * self.r - self.k * th


def _solve_spd(a: list[list[float]], b: list[float]) -> list[float]:
    """Solve a small symmetric positive-definite system by Gaussian elimination (no pivoting)."""
    n = len(b)
    a = [row[:] for row in a]
    b = b[:]
    for i in range(n):
        for j in range(i + 1, n):
            f = a[j][i] / a[i][i]
            for m in range(i, n):
                a[j][m] -= f * a[i][m]
            b[j] -= f * b[i]
    x = [0.0] * n
    for i in reversed(range(n)):
        x[i] = (b[i] - sum(a[i][m] * x[m] for m in range(i + 1, n))) / a[i][i]
    return x


class SheathFriction:
    """Capstan ratio ``g`` of each tendon's sheath: joint-side over motor-side tension.

    Euler-Eytelwein bounds it, ``exp(-mu_wrap) <= g <= exp(mu_wrap)``: the lower end while the
    tendon slides towards its motor (loading), the upper while it slides away. ``stick`` (the
    default): between them the tendon sticks in the sheath and the joint side keeps its tension,
    so on a reversal the motor side unloads through the band before the finger moves.
    ``dahl``: ``g = exp(-mu_wrap * s)``, ``s`` a Dahl state of the travel that turns over
    ``slip_mm``; it lets the joint side gain tension as the motor releases (docs/twin.md).
    """

    def __init__(
        self,
        cfg: TwinFriction,
        flexor_mu_wrap: float,
        extensor_mu_wrap: float,
        fibre: FibreTendon | None = None,
    ) -> None:
        self.enabled = cfg.enabled
        self.model = cfg.model
        self.slip_mm = cfg.slip_mm
        self.mu = (float(flexor_mu_wrap), float(extensor_mu_wrap))
        if self.model == "stick" and fibre is None:
            raise ValueError("SheathFriction: the stick model needs the tendon's fibre law")
        self.fibre = fibre
        self.s = [0.0, 0.0]
        #: The ratios of the last step (a slack tendon keeps its own: no tension to hold).
        self.g = [1.0, 1.0]
        #: Each tendon's capstan band ``(exp(-mu_wrap), exp(mu_wrap))``.
        self.band = tuple((math.exp(-mu), math.exp(mu)) for mu in self.mu)

    def update(
        self, d_flexor_mm: float, d_extensor_mm: float, state: FingerState | None = None
    ) -> tuple[float, float]:
        """Advance by the motors' travel this step from the finger's last ``state``; return
        the (flexor, extensor) ratios."""
        if not self.enabled:
            return 1.0, 1.0
        if self.model == "dahl":
            # Flexor take-up pulls its tendon towards the motor; extensor release lets it go.
            for i, dx in enumerate((d_flexor_mm, -d_extensor_mm)):
                if dx != 0.0:
                    target = 1.0 if dx > 0 else -1.0
                    self.s[i] = target + (self.s[i] - target) * math.exp(-abs(dx) / self.slip_mm)
            return math.exp(-self.mu[0] * self.s[0]), math.exp(-self.mu[1] * self.s[1])
        if state is None:
            raise ValueError("SheathFriction.update: the stick model needs the last state")
        assert self.fibre is not None
        # The motor side after this step's travel with the joints where they were; the joint
        # side as it was. Their ratio stays inside the band: the end it meets is a slide.
        motor_n = (
            self.fibre.tension_n(state.flexor_stretch_mm + d_flexor_mm),
            self.fibre.tension_n(state.extensor_stretch_mm - d_extensor_mm),
        )
        joint_n = (state.flexor_joint_n, state.extensor_joint_n)
        for i in range(2):
            if motor_n[i] > 1e-9:
                lo, hi = self.band[i]
                self.g[i] = min(max(joint_n[i] / motor_n[i], lo), hi)
        return self.g[0], self.g[1]
