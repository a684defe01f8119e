"""Finger kinematics in pure numpy: tendon excursions, motor ticks, forward kinematics, inverse.

Conventions (thesis ch. IV-V): joints are DIP ``theta1``, PIP ``theta2``, MCP ``theta3``, flexion
positive, in degrees at every public boundary. The finger lies in the x-z plane, pointing along
+x when straight; flexion rotates each link about +y, so the tip moves towards -z (the palm).
Every geometric number comes from a :class:`rig.config.RigConfig` (``configs/rig/*.yaml``); the
functions take the relevant config node and default to the repository's twin config. See
docs/design.md, "Kinematics".
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rig.config import FingerConfig, JointRangesDeg, MotorConfig, default_rig

FloatArray = NDArray[np.float64]


def _finger(finger: FingerConfig | None) -> FingerConfig:
    return finger if finger is not None else default_rig().finger


def _motor(motor: MotorConfig | None) -> MotorConfig:
    return motor if motor is not None else default_rig().motor


# --------------------------------------------------------------------------------------------
# Tendon space (eqs. 30-31, Table 6)


def flexor_path_mm(theta_deg: ArrayLike, a_mm: float, b_mm: float, phi_deg: float) -> FloatArray:
    """Palmar path length across one joint: ``d(theta) = sqrt(a^2 + b^2 - 2ab cos(phi - theta))``.

    The flexor takes the shortest line across the joint (law of cosines, eq. 31), so the path
    shortens as the joint flexes and the flexor motor must take the difference up.
    """
    theta = np.radians(np.asarray(theta_deg, dtype=np.float64))
    phi = np.radians(phi_deg)
    return np.sqrt(a_mm**2 + b_mm**2 - 2.0 * a_mm * b_mm * np.cos(phi - theta))


def _joints_with_geometry(
    dip_deg: ArrayLike, pip_deg: ArrayLike, mcp_deg: ArrayLike, finger: FingerConfig | None
) -> list[tuple[FloatArray, float, float, float, float]]:
    """Broadcast the joint angles and pair each with its Table 6 row.

    Returns ``[(theta_deg, a_mm, b_mm, phi_deg, r_mm)]`` for DIP, PIP, MCP in order.
    """
    g = _finger(finger).tendon
    angles = np.broadcast_arrays(
        *(np.asarray(v, dtype=np.float64) for v in (dip_deg, pip_deg, mcp_deg))
    )
    rows = zip(
        g.a_mm.as_tuple(), g.b_mm.as_tuple(), g.phi_deg.as_tuple(), g.r_mm.as_tuple(), strict=True
    )
    return [(theta, *row) for theta, row in zip(angles, rows, strict=True)]


def tendon_excursions(
    dip_deg: ArrayLike,
    pip_deg: ArrayLike,
    mcp_deg: ArrayLike,
    finger: FingerConfig | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Tendon travel from the straight pose needed to reach the given joint angles.

    Parameters
    ----------
    dip_deg, pip_deg, mcp_deg
        Joint flexion angles in degrees; any broadcastable shapes.
    finger
        Finger geometry (Table 6); default the repository's rig config.

    Returns
    -------
    flexor_mm
        Flexor taken up, ``sum_i d_i(0) - d_i(theta_i)`` (eq. 31, corrected form), >= 0 in flexion.
    extensor_mm
        Extensor released, ``sum_i r_i theta_i`` (eq. 30).

    Examples
    --------
    >>> f, e = tendon_excursions(0.0, 0.0, 90.0)
    >>> round(float(e), 4)  # r_mcp * pi/2 = 6.90 * 1.5708
    10.8385
    """
    joints = _joints_with_geometry(dip_deg, pip_deg, mcp_deg, finger)
    flexor = np.zeros(joints[0][0].shape)
    extensor = np.zeros(joints[0][0].shape)
    for theta, a, b, phi, r in joints:
        flexor = flexor + flexor_path_mm(0.0, a, b, phi) - flexor_path_mm(theta, a, b, phi)
        extensor = extensor + r * np.radians(theta)
    return flexor, extensor


def tendon_jacobian_mm_per_rad(
    dip_deg: ArrayLike,
    pip_deg: ArrayLike,
    mcp_deg: ArrayLike,
    finger: FingerConfig | None = None,
) -> FloatArray:
    """Moment arms ``dl/dtheta`` (eq. 32) in mm per radian, shape ``(..., 2, 3)``.

    Row 0 is the flexor take-up, row 1 the extensor release; columns are DIP, PIP, MCP. The
    transpose maps tendon tensions to joint torques (``tau = J^T f``).
    """
    joints = _joints_with_geometry(dip_deg, pip_deg, mcp_deg, finger)
    out = np.empty((*joints[0][0].shape, 2, 3))
    for j, (theta, a, b, phi, r) in enumerate(joints):
        d = flexor_path_mm(theta, a, b, phi)
        # d(d)/dtheta = -a b sin(phi - theta) / d, and the take-up is its negative.
        out[..., 0, j] = a * b * np.sin(np.radians(phi) - np.radians(theta)) / d
        out[..., 1, j] = r
    return out


# --------------------------------------------------------------------------------------------
# Motor space


def ticks_from_mm(mm: ArrayLike, motor: MotorConfig | None = None) -> FloatArray:
    """Motor ticks that wind ``mm`` of tendon on the pulley (``theta_m = l / r_m``).

    Examples
    --------
    >>> float(ticks_from_mm(2 * 3.141592653589793 * 8.0))  # one turn of the 8 mm pulley
    4096.0
    """
    m = _motor(motor)
    return np.asarray(mm, dtype=np.float64) / m.pulley_radius_mm * (m.ticks_per_rev / (2 * np.pi))


def mm_from_ticks(ticks: ArrayLike, motor: MotorConfig | None = None) -> FloatArray:
    """Tendon length wound by ``ticks`` motor ticks; the inverse of :func:`ticks_from_mm`."""
    m = _motor(motor)
    return np.asarray(ticks, dtype=np.float64) * (2 * np.pi / m.ticks_per_rev) * m.pulley_radius_mm


def load_units_from_tendon_n(force_n: ArrayLike, motor: MotorConfig | None = None) -> FloatArray:
    """Present-load units (0.1 % of stall torque) a tendon tension ``force_n`` puts on the motor.

    Examples
    --------
    >>> float(load_units_from_tendon_n(1.75))  # 1.75 N on the 8 mm pulley of a 1.4 N m motor
    10.0
    """
    m = _motor(motor)
    return np.asarray(force_n, dtype=np.float64) * (
        1000.0 * m.pulley_radius_mm / m.stall_torque_nmm
    )


def tendon_n_from_load_units(load: ArrayLike, motor: MotorConfig | None = None) -> FloatArray:
    """Tendon tension from present-load units; the inverse of :func:`load_units_from_tendon_n`."""
    m = _motor(motor)
    return np.asarray(load, dtype=np.float64) * (m.stall_torque_nmm / (1000.0 * m.pulley_radius_mm))


# --------------------------------------------------------------------------------------------
# Joint limits


def joint_limits_deg(finger: FingerConfig | None = None, *, hard: bool = False) -> FloatArray:
    """Joint ranges as an array of shape ``(3, 2)`` (rows DIP, PIP, MCP; columns min, max).

    ``hard=False`` gives the operating ranges used by protocols, ``hard=True`` the mechanical stops.
    """
    f = _finger(finger)
    ranges: JointRangesDeg = f.hard_stops_deg if hard else f.operating_deg
    return np.asarray(ranges.as_array_like(), dtype=np.float64)


def clip_to_limits(
    angles_deg: ArrayLike, finger: FingerConfig | None = None, *, hard: bool = False
) -> FloatArray:
    """Clip joint angles of shape ``(..., 3)`` into the joint ranges."""
    lim = joint_limits_deg(finger, hard=hard)
    return np.clip(np.asarray(angles_deg, dtype=np.float64), lim[:, 0], lim[:, 1])


# --------------------------------------------------------------------------------------------
# Forward kinematics by product of exponentials (eq. 20)


def _rotation_y(theta_rad: FloatArray) -> FloatArray:
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    r = np.zeros((*np.shape(theta_rad), 3, 3))
    r[..., 0, 0] = c
    r[..., 0, 2] = s
    r[..., 1, 1] = 1.0
    r[..., 2, 0] = -s
    r[..., 2, 2] = c
    return r


def twist_exp(omega: ArrayLike, q: ArrayLike, theta_rad: ArrayLike) -> FloatArray:
    """``exp(xi^ theta)`` for a revolute twist with unit axis ``omega`` through point ``q``.

    With ``v = -omega x q`` (eq. 21) the exponential is ``[[R, (I - R) q], [0, 1]]``, where ``R``
    is Rodrigues' rotation; returned with shape ``(..., 4, 4)``.
    """
    w = np.asarray(omega, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    th = np.asarray(theta_rad, dtype=np.float64)
    w_hat = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    s, c = np.sin(th)[..., None, None], np.cos(th)[..., None, None]
    rot = np.eye(3) + s * w_hat + (1.0 - c) * (w_hat @ w_hat)
    g = np.zeros((*th.shape, 4, 4))
    g[..., :3, :3] = rot
    g[..., :3, 3] = (np.eye(3) - rot) @ q
    g[..., 3, 3] = 1.0
    return g


class FingerPose(NamedTuple):
    """Positions in the base frame (mm), each of shape ``(..., 3)``."""

    base: FloatArray
    mcp: FloatArray
    pip: FloatArray
    dip: FloatArray
    tip: FloatArray

    def stacked(self) -> FloatArray:
        """All five points, base to tip, shape ``(..., 5, 3)``."""
        return np.stack(self, axis=-2)


#: Flexion axis of every joint (rotation about +y moves +x towards -z, the palm).
FLEXION_AXIS = np.array([0.0, 1.0, 0.0])
#: Axis of the thesis's base joint theta1: abduction about the palm normal (Figs. 26-28), the
#: same axis as the dynamics' (:mod:`rig.dynamics`).
ABDUCTION_AXIS = np.array([0.0, 0.0, 1.0])


def forward_kinematics(
    dip_deg: ArrayLike,
    pip_deg: ArrayLike,
    mcp_deg: ArrayLike,
    finger: FingerConfig | None = None,
    abduction_deg: ArrayLike = 0.0,
) -> FingerPose:
    """Joint and fingertip positions by the product of exponentials (eq. 20).

    The chain has four revolute joints as in the thesis's Figure 24: a base joint theta1 at the
    origin, abduction about the palm normal (fixed at 0 on this finger unless given), then the
    flexion joints MCP at the end of the metacarpal, PIP and DIP.

    Parameters
    ----------
    dip_deg, pip_deg, mcp_deg
        Joint angles in degrees, broadcastable.
    finger
        Link lengths; default the repository's rig config.
    abduction_deg
        Rotation of the whole finger about the palm normal (``+z``) at the base.

    Returns
    -------
    FingerPose
        ``base``, ``mcp``, ``pip``, ``dip`` and ``tip`` positions in mm.
    """
    lengths = _finger(finger).link_lengths_mm.as_tuple()
    angles = np.broadcast_arrays(
        np.asarray(abduction_deg, dtype=np.float64),
        np.asarray(mcp_deg, dtype=np.float64),
        np.asarray(pip_deg, dtype=np.float64),
        np.asarray(dip_deg, dtype=np.float64),
    )
    # Reference configuration: joint i sits at the summed length of the links before it.
    x_joint = np.concatenate([[0.0], np.cumsum(lengths)])  # base, mcp, pip, dip, tip
    points_ref = np.stack([np.array([x, 0.0, 0.0, 1.0]) for x in x_joint])  # (5, 4)
    g = np.broadcast_to(np.eye(4), (*angles[0].shape, 4, 4)).copy()
    out = [np.broadcast_to(points_ref[0, :3], (*angles[0].shape, 3)).copy()]
    for i, theta in enumerate(angles):
        axis = ABDUCTION_AXIS if i == 0 else FLEXION_AXIS
        g = g @ twist_exp(axis, points_ref[i, :3], np.radians(theta))
        # The point at the far end of link i moves with every joint up to and including i.
        out.append((g @ points_ref[i + 1])[..., :3])
    return FingerPose(*out)


# --------------------------------------------------------------------------------------------
# Inverse used by protocols: desired total angle -> joints -> tendon commands


def joint_angles_from_total(total_deg: ArrayLike, finger: FingerConfig | None = None) -> FloatArray:
    """Spread a desired total flexion over DIP, PIP and MCP by the configured coupling.

    The finger is underactuated (two tendons, three joints), so the share each joint takes
    under a given pre-tension is a property of the rig (``finger.coupling``, normalised to sum
    to one). A joint that reaches its operating limit hands the remainder to the others, so the
    total is met wherever the operating ranges allow it.

    Returns
    -------
    ndarray
        Shape ``(..., 3)``, columns DIP, PIP, MCP in degrees.
    """
    f = _finger(finger)
    total = np.asarray(total_deg, dtype=np.float64)
    w = np.asarray(f.coupling.as_tuple(), dtype=np.float64)
    w = w / w.sum()
    lim = joint_limits_deg(f)
    lo_total, hi_total = lim[:, 0].sum(), lim[:, 1].sum()
    target = np.clip(total, lo_total, hi_total)[..., None]
    angles = np.broadcast_to(lim[:, 0], (*total.shape, 3)).copy()
    free = np.ones_like(angles, dtype=bool)
    # At most three rounds: each round saturates at least one joint or meets the target.
    for _ in range(3):
        remaining = target - angles.sum(axis=-1, keepdims=True)
        share = np.where(free, w, 0.0)
        share_sum = share.sum(axis=-1, keepdims=True)
        share = np.divide(share, share_sum, out=np.zeros_like(share), where=share_sum > 0)
        proposal = angles + share * remaining
        over = proposal > lim[:, 1]
        angles = np.where(over, lim[:, 1], proposal)
        free &= ~over
        if not over.any():
            break
    return angles


class JointSpread:
    """:func:`joint_angles_from_total` for one float at a time, in plain Python (~1 us).

    The live estimator's scalar path calls the joint priors once per control tick; the array
    function costs tens of microseconds of numpy dispatch on a scalar. Same rule, same rounds,
    on the limits and coupling read once; ``tests/rig/test_kinematics.py`` holds the two equal.
    """

    def __init__(self, finger: FingerConfig | None = None) -> None:
        f = _finger(finger)
        w = [float(v) for v in f.coupling.as_tuple()]
        self.weights = [v / sum(w) for v in w]
        lim = joint_limits_deg(f)
        self.lo = [float(v) for v in lim[:, 0]]
        self.hi = [float(v) for v in lim[:, 1]]
        self.lo_total, self.hi_total = sum(self.lo), sum(self.hi)
        # The first round with every joint free, as the loop computes it (the common case).
        w_sum = self.weights[0] + self.weights[1] + self.weights[2]
        self._first = [w / w_sum for w in self.weights]

    def __call__(self, total_deg: float) -> list[float]:
        """DIP, PIP, MCP in degrees for a total flexion (NaN gives NaN)."""
        if total_deg != total_deg:  # NaN: the array rule gives NaN joints
            return [math.nan, math.nan, math.nan]
        target = min(max(total_deg, self.lo_total), self.hi_total)
        lo, hi, first = self.lo, self.hi, self._first
        remaining = target - (lo[0] + lo[1] + lo[2])
        a0, a1, a2 = (
            lo[0] + first[0] * remaining,
            lo[1] + first[1] * remaining,
            lo[2] + first[2] * remaining,
        )
        if a0 <= hi[0] and a1 <= hi[1] and a2 <= hi[2]:
            return [a0, a1, a2]
        angles = list(lo)
        free = [True, True, True]
        for _ in range(3):
            remaining = target - (angles[0] + angles[1] + angles[2])
            share = [w if ok else 0.0 for w, ok in zip(self.weights, free, strict=True)]
            share_sum = share[0] + share[1] + share[2]
            over_any = False
            for j in range(3):
                proposal = angles[j] + (share[j] / share_sum if share_sum > 0 else 0.0) * remaining
                if proposal > self.hi[j]:
                    angles[j] = self.hi[j]
                    free[j] = False
                    over_any = True
                else:
                    angles[j] = proposal
            if not over_any:
                break
        return angles


def tendon_commands_from_total(
    total_deg: ArrayLike, finger: FingerConfig | None = None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Joint angles and tendon excursions for a desired total flexion.

    Returns
    -------
    joints_deg, flexor_mm, extensor_mm
        Joint angles ``(..., 3)`` and the tendon travel from the straight pose that reaches them.
    """
    joints = joint_angles_from_total(total_deg, finger)
    flexor, extensor = tendon_excursions(joints[..., 0], joints[..., 1], joints[..., 2], finger)
    return joints, flexor, extensor


def total_from_tendons_deg(
    flexor_mm: ArrayLike,
    extensor_mm: ArrayLike,
    finger: FingerConfig | None = None,
    tables: tuple[FloatArray, FloatArray, FloatArray] | None = None,
) -> FloatArray:
    """Total flexion from the two tendon travels through the nominal geometry (no learning).

    Each travel is inverted along :func:`tendon_commands_from_total` (monotonic in the total
    angle) by interpolation, and the flexor and extensor estimates are averaged. This is the
    tendon-kinematics inverse: the evaluation's baseline, and the prior a residual model learns
    its correction on. ``tables`` (:func:`kinematic_inverse_tables`) saves rebuilding the grid
    in a loop.

    Examples
    --------
    >>> _, f, e = tendon_commands_from_total([30.0, 90.0])
    >>> np.round(total_from_tendons_deg(f, e), 3).tolist()
    [30.0, 90.0]
    """
    grid, flexor_tab, extensor_tab = tables or kinematic_inverse_tables(finger)
    total_f = np.interp(np.asarray(flexor_mm, dtype=np.float64), flexor_tab, grid)
    total_e = np.interp(np.asarray(extensor_mm, dtype=np.float64), extensor_tab, grid)
    return 0.5 * (total_f + total_e)


def kinematic_inverse_tables(
    finger: FingerConfig | None = None, n_grid: int = 2001
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(total_deg, flexor_mm, extensor_mm)`` on a grid to 1.5x the calibration range."""
    f = _finger(finger)
    grid = np.linspace(0.0, max(f.total_angle_deg[1], 1.0) * 1.5, n_grid)
    _, flexor, extensor = tendon_commands_from_total(grid, f)
    return grid, flexor, extensor
