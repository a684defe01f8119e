"""What the grasping plants (:mod:`rig.twin`) and the grasp controllers share (numpy only).

The thesis's reduced gripper plant (ch. II eqs. 3-6), the bottle experiment's scenario, the
pad's bend (eq. 1) and the stick / pre-slip / slip phases. See docs/controllers.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Standard gravity, m/s^2.
GRAVITY_M_S2 = 9.81

STICK, PRE_SLIP, SLIP = 0, 1, 2
PHASES = ("stick", "pre_slip", "slip")


@dataclass(frozen=True)
class ReducedPlant:
    """The thesis's eq. 6, ``x' = a x + b (u - Theta)``, from the gripper model of eqs. 3-5."""

    a: float
    b: float
    theta: float

    def rate(self, x: float, u: float) -> float:
        """``x'`` at state ``x`` (slip, m) and input ``u`` (grip displacement ``y``, m)."""
        return self.a * x + self.b * (u - self.theta)


def reduced_plant(sigma0: float, sigma3: float, k: float, mu: float, alpha: float) -> ReducedPlant:
    """Eq. 5 as eq. 6: ``a = -sigma0/sigma3``, ``b = mu k / sigma3``, ``Theta = -alpha / k``.

    Parameters
    ----------
    sigma0, sigma3
        Contact stiffness (N/m) and lumped damping ``sigma3 = sigma1 + sigma2`` (N s/m), eq. 4.
    k, mu, alpha
        Gripper spring (N/m), friction coefficient, and the constant of ``F_n = k y + alpha``
        (N), eq. 3.

    Examples
    --------
    Table 3 (sigma0 15, sigma3 10, k 14, mu 1.5):

    >>> p = reduced_plant(15.0, 10.0, 14.0, 1.5, 0.014)
    >>> round(p.a, 4), round(p.b, 4), round(p.theta, 6)
    (-1.5, 2.1, -0.001)
    """
    if sigma3 <= 0 or k <= 0:
        raise ValueError(f"reduced_plant: sigma3 and k must be > 0, got {sigma3}, {k}")
    return ReducedPlant(a=-sigma0 / sigma3, b=mu * k / sigma3, theta=-alpha / k)


@dataclass
class BottleScenario:
    """The thesis's bottle experiment: weight added up to 500 g.

    Every value comes from ``params.bottle`` of ``configs/controller/grasp_*.yaml``.
    """

    #: Bottle mass at the start (Fig. 7: 300 g).
    mass0_kg: float = field(metadata={"gt": 0.0})
    #: Mass once all pebbles are in (ch. II 4.2: up to 500 g).
    mass_final_kg: float = field(metadata={"gt": 0.0})
    pour_start_s: float = field(metadata={"ge": 0.0})
    pour_duration_s: float = field(metadata={"gt": 0.0})
    #: First lump of pebbles, the height it falls, and how long its impact lasts.
    impact_mass_kg: float = field(metadata={"ge": 0.0})
    impact_height_m: float = field(metadata={"ge": 0.0})
    impact_duration_s: float = field(metadata={"gt": 0.0})
    #: The stream thins out over its last this many seconds.
    stream_ramp_s: float = field(metadata={"ge": 0.0})
    #: Time after the impact before "after the first impact" figures are taken.
    impact_settle_s: float = field(metadata={"ge": 0.0})
    #: Jaw distance at which both pads just touch the bottle, mm.
    contact_distance_mm: float = field(metadata={"gt": 0.0})
    #: Jaw distance when the run starts (the grasp before any control), mm.
    initial_distance_mm: float = field(metadata={"gt": 0.0})

    def __validate__(self, path: str) -> None:
        from rig.config import ConfigError

        if self.initial_distance_mm >= self.contact_distance_mm:
            raise ConfigError(
                f"{path}.initial_distance_mm: {self.initial_distance_mm} does not squeeze the "
                f"bottle (contact_distance_mm {self.contact_distance_mm})"
            )
        if self.mass_final_kg < self.mass0_kg + self.impact_mass_kg:
            raise ConfigError(
                f"{path}.mass_final_kg: {self.mass_final_kg} is below mass0_kg + "
                f"impact_mass_kg ({self.mass0_kg + self.impact_mass_kg})"
            )

    @property
    def impact_end_s(self) -> float:
        """When the first lump's impact is over."""
        return self.pour_start_s + self.impact_duration_s

    def mass_and_push(self, t_s: float) -> tuple[float, float]:
        """``(mass in kg, downward push of the falling pebbles in N)`` at ``t_s``."""
        t0 = self.pour_start_s
        if t_s < t0:
            return self.mass0_kg, 0.0
        v_fall = math.sqrt(2.0 * GRAVITY_M_S2 * self.impact_height_m)
        mass = self.mass0_kg + self.impact_mass_kg
        push = 0.0
        if t_s < t0 + self.impact_duration_s:
            # Half-sine pulse whose integral is the lump's momentum m v.
            phase = math.pi * (t_s - t0) / self.impact_duration_s
            push += self.impact_mass_kg * v_fall * math.pi / (2.0 * self.impact_duration_s)
            push *= math.sin(phase)
        stream_kg = self.mass_final_kg - self.mass0_kg - self.impact_mass_kg
        # The stream thins out over its last ramp (cosine), so it does not stop with a jolt.
        dur, ramp = self.pour_duration_s, min(self.stream_ramp_s, self.pour_duration_s)
        rate0 = stream_kg / (dur - 0.5 * ramp)
        tau = t_s - t0
        if tau < dur - ramp:
            mass += rate0 * tau
            rate = rate0
        elif tau < dur:
            tp = tau - (dur - ramp)
            mass += rate0 * (
                dur - ramp + 0.5 * tp + ramp / (2.0 * math.pi) * math.sin(math.pi * tp / ramp)
            )
            rate = rate0 * 0.5 * (1.0 + math.cos(math.pi * tp / ramp))
        else:
            mass += stream_kg
            rate = 0.0
        push += rate * v_fall  # momentum flux of the stream
        return mass, push


def deformation_from_tilt_mm(tilt_rad: np.ndarray | float, pad_height_mm: float) -> np.ndarray:
    """Eq. 1: lateral tip deflection ``z = (l/theta)(1 - cos theta)`` of a ridge bent by ``theta``.

    Odd in ``theta`` (a tilt the other way deflects the other way); ``z -> l theta / 2`` at 0.

    Examples
    --------
    >>> float(deformation_from_tilt_mm(math.radians(10.0), 15.0).round(4))
    1.3057
    """
    th = np.asarray(tilt_rad, dtype=float)
    a = np.abs(th)
    small = a < 1e-6
    safe = np.where(small, 1.0, a)
    z = np.where(small, 0.5 * a, (1.0 - np.cos(safe)) / safe) * pad_height_mm
    return np.sign(th) * z


def tilt_from_deformation_rad(
    deformation_mm: np.ndarray | float, pad_height_mm: float
) -> np.ndarray:
    """Inverse of eq. 1 by Newton's method (monotone up to ``theta`` = 2.33 rad), vectorised.

    Examples
    --------
    >>> z = deformation_from_tilt_mm(0.3, 15.0)
    >>> float(tilt_from_deformation_rad(z, 15.0).round(9))
    0.3
    """
    z = np.asarray(deformation_mm, dtype=float)
    # (1 - cos t)/t peaks at 0.7246 (t = 2.331 rad): deflections past that have no tilt.
    h = np.minimum(np.abs(z) / pad_height_mm, 0.7246)
    th = 2.0 * h  # small-angle start, h = t/2 - t^3/24 + ...
    for _ in range(6):
        t = np.maximum(th, 1e-9)
        f = (1.0 - np.cos(t)) / t - h
        df = (t * np.sin(t) - (1.0 - np.cos(t))) / (t * t)
        th = np.clip(t - f / np.where(np.abs(df) < 1e-12, 1e-12, df), 0.0, 2.331)
    return np.sign(z) * np.where(h == 0, 0.0, th)


def tilt_rad_scalar(deformation_mm: float, pad_height_mm: float) -> float:
    """Scalar inverse of eq. 1 for the 1 kHz loop (numpy on 0-d arrays costs ~30x more)."""
    h = min(abs(deformation_mm) / pad_height_mm, 0.7246)
    if h == 0.0:
        return 0.0
    t = 2.0 * h
    for _ in range(6):
        c, s = math.cos(t), math.sin(t)
        f = (1.0 - c) / t - h
        df = (t * s - (1.0 - c)) / (t * t)
        t_new = min(max(t - f / df, 1e-9), 2.331)
        if abs(t_new - t) < 1e-13:
            t = t_new
            break
        t = t_new
    return math.copysign(t, deformation_mm)


@dataclass(frozen=True)
class StickSlipRecord:
    """One test: board samples (time, I/I0) with the twin's phase at each, the ridge's ``z`` and
    the normal force."""

    t_s: np.ndarray
    ratio: np.ndarray
    truth: np.ndarray
    deformation_mm: np.ndarray
    normal_force_n: np.ndarray | None = None
