"""The loading-machine test of the thesis's Fig. 6 on the twin's tactile pad (ch. I 3), numpy only.

:func:`simulate_stick_slip` presses an indenter into the pad's ridge, holds it at that height and
moves it sideways at a uniform speed: the ridge carries it through a LuGre contact (solved by the
same semi-implicit step as :class:`rig.twin.lugre.GraspContact`) until it breaks away once and
the indenter slides off. The record holds every board sample with the twin's true phase (stick,
pre-slip, slip). The model and its numbers: docs/controllers.md, "Stick / pre-slip / slip".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.config import TactileConfig
from rig.grasp_model import PRE_SLIP, SLIP, STICK, StickSlipRecord, tilt_rad_scalar
from rig.twin.tactile import TactileSensor


@dataclass(frozen=True)
class StickSlipTest:
    """The loading-machine test (``configs/tactile/stickslip.yaml``)."""

    stage_speed_mm_s: float
    rest_s: float
    duration_s: float
    dt_s: float
    contact_stiffness_n_per_mm: float
    contact_damping_n_s_per_mm: float
    stribeck_velocity_mm_s: float
    pre_slip_share: float
    slip_share: float
    contact_length_mm: float
    release_tail_s: float


def tip_drop_mm(deformation_mm: float, pad_height_mm: float) -> float:
    """How far the ridge's tip sinks when bent to deflection ``z``: ``l (1 - sin t / t)``, mm.

    Examples
    --------
    >>> round(tip_drop_mm(0.0, 15.0), 9), round(tip_drop_mm(2.0, 15.0), 3)
    (0.0, 0.179)
    """
    th = abs(tilt_rad_scalar(deformation_mm, pad_height_mm))
    if th < 1e-9:
        return 0.0
    return pad_height_mm * (1.0 - math.sin(th) / th)


def simulate_stick_slip(
    tac: TactileConfig,
    test: StickSlipTest,
    mu_static: float,
    mu_coulomb: float,
    normal_force_n: float,
    seed: int,
) -> StickSlipRecord:
    """Run the Fig. 6 test once on ``tac`` (its ``material``); see the module notes."""
    mat = tac.materials[tac.material]
    k_r, k_n = mat.lateral_stiffness_n_per_mm, mat.normal_stiffness_n_per_mm
    c_r = tac.lateral_damping_n_s_per_mm
    s0, s1 = test.contact_stiffness_n_per_mm, test.contact_damping_n_s_per_mm
    press_mm = normal_force_n / k_n  # the indenter's depth once pressed to F0, then held
    sensor = TactileSensor(tac, np.random.default_rng(seed))
    dt = test.dt_s
    n = round(test.duration_s / dt)
    z = zeta = 0.0
    v_rel = 0.0
    slid = 0.0  # the indenter's slide across the ridge's top, mm
    released_at = math.inf
    t_out, r_out, ph_out, z_out, f_out = [], [], [], [], []
    last_t = -math.inf
    for i in range(n + 1):
        t = i * dt
        if t > released_at + test.release_tail_s:
            break
        v = test.stage_speed_mm_s if t >= test.rest_s else 0.0
        on_top = max(0.0, 1.0 - slid / test.contact_length_mm)
        f_n = k_n * max(0.0, press_mm - tip_drop_mm(z, tac.pad_height_mm)) * on_top
        s = v_rel / test.stribeck_velocity_mm_s
        g = f_n * (mu_coulomb + (mu_static - mu_coulomb) * math.exp(-s * s))
        # No normal force, no friction: the contact bristles let go at once.
        r = 1.0 / (1.0 + dt * s0 * abs(v_rel) / g) if g > 1e-9 else 0.0
        rhs = s0 * r * (zeta + dt * v) + s1 * (r * (zeta + dt * v) - zeta) / dt - k_r * z
        w = rhs / (k_r * dt + c_r + s0 * r * dt + s1 * r)
        zeta_new = r * (zeta + dt * (v - w))
        v_rel = v - w
        # What slides: the relative motion less the contact bristles' elastic give.
        sliding = v_rel - (zeta_new - zeta) / dt
        share = sliding / v if v > 0 else 0.0
        slid += dt * max(sliding, 0.0) if f_n > 0 else 0.0
        zeta = zeta_new
        z += dt * w
        if f_n <= 0.0 and t > test.rest_s and released_at == math.inf:
            released_at = t
        sensor.advance(t, dt, f_n, z)
        ts, value = sensor.sample()
        if ts > last_t:
            last_t = ts
            phase = STICK
            if share >= test.slip_share or t >= released_at:
                phase = SLIP
            elif share >= test.pre_slip_share:
                phase = PRE_SLIP
            t_out.append(ts)
            r_out.append(value)
            ph_out.append(phase)
            z_out.append(z)
            f_out.append(f_n)
    return StickSlipRecord(
        t_s=np.array(t_out),
        ratio=np.array(r_out),
        truth=np.array(ph_out, dtype=int),
        deformation_mm=np.array(z_out),
        normal_force_n=np.array(f_out),
    )
