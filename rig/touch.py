"""Touch geometry: where the contact stage's flat pad meets the fingertip.

The pad on a linear axis ``u`` (``stage.touch``) first touches the spherical tip at
``s*(theta) = (R(beta) c(theta) + delta - o) . u - r``, ``c(theta)`` the tip's centre by
:func:`rig.kinematics.forward_kinematics` and ``delta``, ``beta`` the mounting's offset and pitch:
one touch measures one combination of the three joint angles. See docs/session_calibration.md,
"The maths".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rig.config import FingerConfig, StageTouchConfig
from rig.kinematics import forward_kinematics

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Mounting:
    """Where a session's mounting puts the finger's base: offset (mm) and pitch (deg)."""

    offset_x_mm: float = 0.0
    offset_z_mm: float = 0.0
    pitch_deg: float = 0.0


def axis(touch: StageTouchConfig) -> FloatArray:
    """The stage's unit direction ``(u_x, u_z)``."""
    a = math.radians(touch.axis_deg)
    return np.array([math.cos(a), math.sin(a)])


def tip_centre_xz_mm(
    dip_deg: ArrayLike,
    pip_deg: ArrayLike,
    mcp_deg: ArrayLike,
    finger: FingerConfig,
    radius_mm: float,
) -> FloatArray:
    """The tip sphere's centre in the base frame, ``(..., 2)`` (x, z), mm: ``radius_mm`` back
    from the distal link's end along the link."""
    pose = forward_kinematics(dip_deg, pip_deg, mcp_deg, finger)
    tip, dip = pose.tip[..., [0, 2]], pose.dip[..., [0, 2]]
    d = tip - dip
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return tip - radius_mm * d


def contact_position_mm(
    theta_deg: ArrayLike,
    finger: FingerConfig,
    touch: StageTouchConfig,
    mounting: Mounting | None = None,
) -> FloatArray:
    """Stage position ``s*`` at which the pad first touches the tip; ``theta_deg`` ``(..., 3)``
    (DIP, PIP, MCP)."""
    th = np.asarray(theta_deg, np.float64)
    m = mounting or Mounting()
    c = tip_centre_xz_mm(th[..., 0], th[..., 1], th[..., 2], finger, touch.tip_radius_mm)
    b = math.radians(m.pitch_deg)
    # Pitch about +y as the joints flex: +x turns towards -z.
    x = math.cos(b) * c[..., 0] + math.sin(b) * c[..., 1] + m.offset_x_mm
    z = -math.sin(b) * c[..., 0] + math.cos(b) * c[..., 1] + m.offset_z_mm
    u = axis(touch)
    o = np.asarray(touch.origin_mm, np.float64)
    return (x - o[0]) * u[0] + (z - o[1]) * u[1] - touch.tip_radius_mm


def contact_jacobian(
    theta_deg: ArrayLike,
    finger: FingerConfig,
    touch: StageTouchConfig,
    mounting: Mounting | None = None,
    step_deg: float = 1e-3,
) -> FloatArray:
    """``d s* / d theta`` (mm / deg) per joint, and per mounting parameter (offset along the
    axis: 1; pitch: mm / deg): ``(..., 4)`` as DIP, PIP, MCP, pitch (central differences)."""
    th = np.asarray(theta_deg, np.float64)
    m = mounting or Mounting()
    out = []
    for j in range(3):
        e = np.zeros(3)
        e[j] = step_deg
        hi = contact_position_mm(th + e, finger, touch, m)
        lo = contact_position_mm(th - e, finger, touch, m)
        out.append((hi - lo) / (2 * step_deg))
    up = Mounting(m.offset_x_mm, m.offset_z_mm, m.pitch_deg + step_deg)
    dn = Mounting(m.offset_x_mm, m.offset_z_mm, m.pitch_deg - step_deg)
    out.append(
        (contact_position_mm(th, finger, touch, up) - contact_position_mm(th, finger, touch, dn))
        / (2 * step_deg)
    )
    return np.stack(out, axis=-1)


def first_contact_point(
    theta_deg: ArrayLike, finger: FingerConfig, touch: StageTouchConfig, link_radius_mm: float
) -> tuple[str, float]:
    """Which part of the finger the advancing pad meets first at ``theta_deg`` (``"tip"`` or a
    joint's name) and the margin (mm) by which the tip leads the nearest other part: a touch
    posture must have the tip first."""
    th = np.asarray(theta_deg, np.float64)
    pose = forward_kinematics(th[0], th[1], th[2], finger)
    u = axis(touch)
    s_tip = float(contact_position_mm(th, finger, touch))
    others = {
        name: float(np.dot(getattr(pose, name)[[0, 2]] - touch.origin_mm, u)) - link_radius_mm
        for name in ("pip", "dip")
    }
    name, s = min(others.items(), key=lambda kv: kv[1])
    return ("tip", s - s_tip) if s_tip <= s else (name, s - s_tip)
