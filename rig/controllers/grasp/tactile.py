"""The soft optical tactile pad (seed chapters I-II): its twin and its calibration inverse.

Numpy only. One lightguide runs through a silicone ridge, cut by a gap between two fibre faces.
The ridge bends as one bristle, so its tip's lateral deflection ``z`` and tilt are tied by eq. 1,
``z = (l / theta)(1 - cos theta)``. The twin follows ch. I's physics from there:

- the tilt opens the gap, ``delta = delta0 + r_gap |theta|`` (Fig. 2e: ~2.2 mm for 5 mm of
  lateral motion), and shifts the faces sideways by ``r_shift |theta|``;
- light crossing the gap: ``g(delta) = 1 / (1 + (delta / gap_scale)^2)`` (the Fig. 3e curve,
  flat below the thesis's 4 mm), times the overlap of the two offset cores;
- the normal force presses the ridge: ``n(F) = 1 - s_F F``, linear over 1-5 N (Fig. 5b-c), ``s_F``
  per material (Dragon Skin 10, Mold Star 20T);
- viscoelastic hysteresis (Fig. 5d-e): a share of the loss creeps with ``hysteresis_tau_s``;
- the 3 Hz first-order bandwidth (Fig. 5f), white noise, samples at the board rate.

So ``I / I0 = n(F) * t(theta)`` with ``t(theta) = g(delta) / g(delta0) * overlap``; the sensor is
symmetric (ch. I 2: bilateral detection), so only ``|theta|`` is seen. Over 0-10 deg ``t`` is
close to the thesis's straight fit ``f(theta) = p1 theta + p2`` (``p1 = -0.03871``/deg,
``p2 = 1.002``), which :mod:`pipeline.tactile.tilt_fit` refits from twin data.

- :class:`TactileSensor` is the twin's pad.
- :class:`TactileCalibration` is what a controller uses: a line ``f`` (the thesis's, or an exported
  calibration) inverted, from intensity to normal force (untilted pad) and, given the normal
  force, to tilt and deformation ``z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rig.config import TactileConfig, TactileOpticsConfig

if TYPE_CHECKING:
    from rig.controllers.grasp.tactile_fit import TactileFit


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


def _tilt_rad_scalar(deformation_mm: float, pad_height_mm: float) -> float:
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


def gap_transmittance(gap_mm: np.ndarray | float, optics: TactileOpticsConfig) -> np.ndarray:
    """Light crossing a gap between two aligned fibre faces, relative to touching (Fig. 3e).

    Examples
    --------
    >>> from rig.config import default_rig
    >>> o = default_rig().tactile.optics
    >>> [round(float(gap_transmittance(d, o)), 3) for d in (0.0, 4.0, 12.0)]
    [1.0, 0.9, 0.5]
    """
    d = np.asarray(gap_mm, dtype=float) / optics.gap_scale_mm
    return 1.0 / (1.0 + d * d)


def face_overlap(shift_mm: np.ndarray | float, diameter_mm: float) -> np.ndarray:
    """Shared area of two circular cores offset sideways by ``shift_mm``, as a share of one.

    Linear near 0 (slope ``-4 / (pi d)``), which is why the thesis's tilt response is a line.

    Examples
    --------
    >>> float(face_overlap(0.0, 1.75)), float(face_overlap(1.75, 1.75))
    (1.0, 0.0)
    """
    u = np.clip(np.abs(np.asarray(shift_mm, dtype=float)) / diameter_mm, 0.0, 1.0)
    return (2.0 / math.pi) * (np.arccos(u) - u * np.sqrt(1.0 - u * u))


def tilt_transmittance(tilt_rad: np.ndarray | float, optics: TactileOpticsConfig) -> np.ndarray:
    """``t(theta)``: the share of the untilted pad's light that crosses the gap at tilt ``theta``.

    Examples
    --------
    >>> from rig.config import default_rig
    >>> o = default_rig().tactile.optics
    >>> round(float(tilt_transmittance(0.0, o)), 6), round(float(tilt_transmittance(0.1745, o)), 3)
    (1.0, 0.614)
    """
    a = np.abs(np.asarray(tilt_rad, dtype=float))
    gap = optics.initial_gap_mm + optics.gap_opening_mm_per_rad * a
    g = gap_transmittance(gap, optics) / gap_transmittance(optics.initial_gap_mm, optics)
    return g * face_overlap(optics.face_shift_mm_per_rad * a, optics.fibre_diameter_mm)


def _tilt_transmittance_scalar(tilt_rad: float, o: TactileOpticsConfig) -> float:
    """:func:`tilt_transmittance` for one float (the 1 kHz loop; numpy on 0-d arrays is slow)."""
    a = abs(tilt_rad)
    g0 = o.initial_gap_mm / o.gap_scale_mm
    g1 = (o.initial_gap_mm + o.gap_opening_mm_per_rad * a) / o.gap_scale_mm
    u = min(o.face_shift_mm_per_rad * a / o.fibre_diameter_mm, 1.0)
    overlap = (2.0 / math.pi) * (math.acos(u) - u * math.sqrt(1.0 - u * u))
    return (1.0 + g0 * g0) / (1.0 + g1 * g1) * overlap


@dataclass(frozen=True)
class TactileReading:
    """What the calibration makes of one intensity sample (``valid`` false: do not use it)."""

    deformation_mm: float
    tilt_deg: float
    valid: bool
    reason: str = ""


class TactileCalibration:
    """A tilt line inverted: intensity ratio -> normal force, tilt, deformation.

    Parameters
    ----------
    cfg
        ``rig.tactile``.
    fit
        An exported calibration (:func:`rig.controllers.grasp.tactile_fit.load_tactile_fit`);
        ``None``: the thesis's line, ``rig.tactile.tilt_slope_per_deg`` / ``tilt_offset``.

    Examples
    --------
    >>> from rig.config import default_rig
    >>> cal = TactileCalibration(default_rig().tactile)
    >>> round(cal.normal_force_n(cal.ratio(3.0, 0.0)), 6)
    3.0
    >>> r = cal.reading(cal.ratio(2.0, 0.5), normal_force_n=2.0)
    >>> round(r.deformation_mm, 6), r.valid
    (0.5, True)
    """

    def __init__(self, cfg: TactileConfig, fit: TactileFit | None = None) -> None:
        self.cfg = cfg
        self.p1_per_deg = fit.p1_per_deg if fit is not None else cfg.tilt_slope_per_deg
        self.p2 = fit.p2 if fit is not None else cfg.tilt_offset

    def ratio(self, normal_force_n: float, deformation_mm: float) -> float:
        """Nominal ``I/I0`` of the calibration (its line; no lag, creep or noise)."""
        tilt_deg = math.degrees(_tilt_rad_scalar(deformation_mm, self._l))
        return self._n(normal_force_n) * self._t_line(abs(tilt_deg))

    def normal_force_n(self, ratio: float, tilt_deg: float = 0.0) -> float:
        """Normal force from ``I/I0`` when the tilt is known (default: untilted pad), N."""
        return (1.0 - ratio / self._t_line(abs(tilt_deg))) / self.cfg.force_slope_per_n

    def tilt_deg(self, ratio: float, normal_force_n: float) -> float:
        """Tilt from ``I/I0`` once the normal force's share is divided out, deg.

        Slightly negative for noise on an untilted pad (kept, so averaging stays unbiased).
        """
        return (ratio / self._n(normal_force_n) - 1.0) * self.p2 / self.p1_per_deg

    def sample_problem(self, ratio: float) -> str | None:
        """Why one intensity sample cannot be used (``None``: it can).

        Examples
        --------
        >>> from rig.config import default_rig
        >>> cal = TactileCalibration(default_rig().tactile)
        >>> cal.sample_problem(0.9) is None, cal.sample_problem(0.0)[:24]
        (True, 'tactile: photodiode dark')
        """
        c = self.cfg
        if not math.isfinite(ratio):
            return "tactile: non-finite sample"
        if ratio <= c.dark_ratio:
            return (
                f"tactile: photodiode dark (I/I0 {ratio:.3f} <= rig.tactile.dark_ratio "
                f"{c.dark_ratio}): LED, fibre or cable"
            )
        if ratio >= c.saturation_ratio:
            return (
                f"tactile: photodiode saturated (I/I0 {ratio:.3f} >= "
                f"rig.tactile.saturation_ratio {c.saturation_ratio}): ambient light or gain"
            )
        return None

    def reading(self, ratio: float, normal_force_n: float) -> TactileReading:
        """Deformation ``z`` (eq. 1) from one sample, flagged invalid when it cannot be trusted.

        ``normal_force_n`` may be a change since a reference (negative: less squeeze).
        """
        problem = self.sample_problem(ratio)
        if problem is None and not math.isfinite(normal_force_n):
            problem = "tactile: non-finite normal force"
        if problem is not None:
            return TactileReading(math.nan, math.nan, False, problem)
        tilt = self.tilt_deg(ratio, normal_force_n)
        if abs(tilt) > self.cfg.max_valid_tilt_deg:
            return TactileReading(
                math.nan,
                tilt,
                False,
                f"tactile: tilt {tilt:.1f} deg beyond {self.cfg.max_valid_tilt_deg} deg",
            )
        z = float(deformation_from_tilt_mm(math.radians(tilt), self._l))
        return TactileReading(z, tilt, True)

    @property
    def _l(self) -> float:
        return self.cfg.pad_height_mm

    def _n(self, normal_force_n: float) -> float:
        # Linear, negative force included: the loop passes changes since the grasp.
        return 1.0 - self.cfg.force_slope_per_n * normal_force_n

    def _t_line(self, tilt_deg: float) -> float:
        return (self.p1_per_deg * tilt_deg + self.p2) / self.p2


def response_gain(cfg: TactileConfig, freq_hz: float, tau_s: float) -> float:
    """``|H|`` of the pad's dynamics at ``freq_hz``: creep share, then a first-order lag."""
    w = 2.0 * math.pi * freq_hz
    phi = cfg.hysteresis_fraction
    h = ((1.0 - phi) + phi / complex(1.0, w * cfg.hysteresis_tau_s)) / complex(1.0, w * tau_s)
    return abs(h)


def elastic_lag_s(cfg: TactileConfig) -> float:
    """Time constant of the lag that puts the whole response -3 dB at ``rig.tactile.bandwidth_hz``.

    The creeping share already loses some gain at 3 Hz, so the lag is a little faster than
    ``1 / (2 pi f)``; found by bisection.
    """
    lo, hi = 0.0, 1.0 / (2.0 * math.pi * cfg.bandwidth_hz)
    if response_gain(cfg, cfg.bandwidth_hz, 0.0) <= 1.0 / math.sqrt(2.0):
        raise ValueError(
            f"rig.tactile.hysteresis_fraction: {cfg.hysteresis_fraction} alone puts the pad below "
            f"-3 dB at {cfg.bandwidth_hz} Hz"
        )
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if response_gain(cfg, cfg.bandwidth_hz, mid) > 1.0 / math.sqrt(2.0):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


class TactileSensor:
    """The twin's pad: gap optics, normal response, hysteresis, 3 Hz lag, noise, board samples.

    Call :meth:`advance` every physics step with the pad's true normal force and deformation;
    :meth:`sample` returns ``(t_s, ratio)`` of the newest board sample. ``stale_after_s``
    injects a board that stops sending (samples keep their old time); ``fault_after_s`` with
    ``fault_kind`` one of ``invalid`` (NaN), ``dark`` (no light reaches the photodiode: 0) or
    ``saturated`` (the ADC at full scale: ``rig.tactile.saturation_ratio``).
    """

    def __init__(self, cfg: TactileConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.tau_s = elastic_lag_s(cfg)
        self.period_s = 1.0 / cfg.rate_hz
        self._y: float | None = None
        self._creep: float | None = None
        self._next_sample_s = 0.0
        self.last_sample: tuple[float, float] = (-math.inf, math.nan)
        self.stale_after_s = math.inf
        self.fault_after_s = math.inf
        self.fault_kind = "invalid"

    def static_ratio(self, normal_force_n: float, deformation_mm: float) -> float:
        """True (noiseless, settled) ``I/I0`` of the pad: ``n(F) * t(theta)``."""
        c = self.cfg
        tilt = _tilt_rad_scalar(deformation_mm, c.pad_height_mm)
        n = 1.0 - c.force_slope_per_n * max(normal_force_n, 0.0)
        return max(n * _tilt_transmittance_scalar(tilt, c.optics), 0.0)

    def advance(
        self, t_s: float, dt_s: float, normal_force_n: float, deformation_mm: float
    ) -> None:
        """Move the optical response on to ``t_s`` and take a board sample when one is due."""
        loss = 1.0 - self.static_ratio(normal_force_n, deformation_mm)
        c = self.cfg
        if self._y is None or self._creep is None:
            self._creep = loss
            self._y = 1.0 - loss
        else:
            # Viscoelastic share of the loss lags the load (hysteresis), then the 3 Hz lag.
            self._creep += (1.0 - math.exp(-dt_s / c.hysteresis_tau_s)) * (loss - self._creep)
            target = 1.0 - (
                (1.0 - c.hysteresis_fraction) * loss + c.hysteresis_fraction * self._creep
            )
            self._y += (1.0 - math.exp(-dt_s / self.tau_s)) * (target - self._y)
        if t_s + 1e-12 >= self._next_sample_s:
            self._next_sample_s += self.period_s
            if t_s >= self.stale_after_s:
                return  # the board went quiet: the last sample stays, with its old time
            value = self._y + c.noise_std * float(self.rng.standard_normal())
            # The ADC clips at full scale.
            value = min(value, c.saturation_ratio)
            if t_s >= self.fault_after_s:
                value = {
                    "invalid": math.nan,
                    "dark": 0.0,
                    "saturated": c.saturation_ratio,
                }[self.fault_kind]
            self.last_sample = (t_s, value)

    def sample(self) -> tuple[float, float]:
        """``(t_s, I/I0)`` of the newest board sample."""
        return self.last_sample
