"""The soft optical tactile pad (seed chapters I-II): its twin and its calibration inverse.

Numpy only. One lightguide runs through a silicone ridge; light falls with the ridge's tilt
(the gap opens, ch. I 2) and with the normal force pressing it (ch. I 3):

    I / I0 = n(F_n) * t(theta),   n(F) = 1 - s_F F,   t(theta) = f(|theta|) / f(0),

with the seed's fit ``f(theta) = p1 theta + p2`` (``p1 = -0.03871``/deg, ``p2 = 1.002``) and a
linear force response (``s_F`` in ``rig.tactile.force_slope_per_n``). The ridge bends as one
bristle, so its tip's lateral deflection and tilt are tied by eq. 1,
``z = (l / theta)(1 - cos theta)``. The sensor is symmetric (ch. I 2: bilateral detection), so
only ``|theta|`` is seen.

- :class:`TactileSensor` is the twin's pad: the static response (the seed's line plus a smooth
  bow with the fit's RMSE, so the calibration is not exact), a first-order lag at the 3 Hz
  bandwidth, white noise, sampled at the board rate.
- :class:`TactileCalibration` is what a controller uses: the seed's line inverted, from intensity
  to normal force (untilted pad) and, given the normal force, to tilt and deformation ``z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.config import TactileConfig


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


def _bow(tilt_deg: np.ndarray, cfg: TactileConfig) -> np.ndarray:
    """Smooth misfit of the real pad around the seed's line: zero-mean and uncorrelated with
    the line over the fit range (a Legendre P2 on it), RMS = the fit's RMSE; constant beyond."""
    lo, hi = cfg.tilt_fit_deg
    u = np.clip((tilt_deg - 0.5 * (lo + hi)) / (0.5 * (hi - lo)), -1.0, 1.0)
    # RMS of P2 over [-1, 1] is 1/sqrt(5).
    return cfg.tilt_fit_rmse * math.sqrt(5.0) * 0.5 * (3.0 * u * u - 1.0)


@dataclass(frozen=True)
class TactileReading:
    """What the calibration makes of one intensity sample (``valid`` false: do not use it)."""

    deformation_mm: float
    tilt_deg: float
    valid: bool
    reason: str = ""


class TactileCalibration:
    """The seed's calibration, inverted: intensity ratio -> normal force, tilt, deformation.

    Parameters
    ----------
    cfg
        ``rig.tactile``.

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

    def __init__(self, cfg: TactileConfig) -> None:
        self.cfg = cfg

    def ratio(self, normal_force_n: float, deformation_mm: float) -> float:
        """Nominal ``I/I0`` of the calibration (the seed's line; no bow, lag or noise)."""
        tilt_deg = math.degrees(_tilt_rad_scalar(deformation_mm, self._l))
        return self._n(normal_force_n) * self._t_line(abs(tilt_deg))

    def normal_force_n(self, ratio: float, tilt_deg: float = 0.0) -> float:
        """Normal force from ``I/I0`` when the tilt is known (default: untilted pad), N."""
        return (1.0 - ratio / self._t_line(abs(tilt_deg))) / self.cfg.force_slope_per_n

    def tilt_deg(self, ratio: float, normal_force_n: float) -> float:
        """Tilt from ``I/I0`` once the normal force's share is divided out, deg.

        Slightly negative for noise on an untilted pad (kept, so averaging stays unbiased).
        """
        c = self.cfg
        return (ratio / self._n(normal_force_n) - 1.0) * c.tilt_offset / c.tilt_slope_per_deg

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
        c = self.cfg
        return (c.tilt_slope_per_deg * tilt_deg + c.tilt_offset) / c.tilt_offset


class TactileSensor:
    """The twin's pad: static response, 3 Hz first-order lag, noise, samples at the board rate.

    Call :meth:`advance` every physics step with the pad's true normal force and deformation;
    :meth:`sample` returns ``(t_s, ratio)`` of the newest board sample. ``stale_after_s``
    injects a board that stops sending (samples keep their old time); ``fault_after_s`` with
    ``fault_kind`` one of ``invalid`` (NaN), ``dark`` (no light reaches the photodiode: 0) or
    ``saturated`` (the ADC at full scale: ``rig.tactile.saturation_ratio``).
    """

    def __init__(self, cfg: TactileConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.tau_s = 1.0 / (2.0 * math.pi * cfg.bandwidth_hz)
        self.period_s = 1.0 / cfg.rate_hz
        self._y: float | None = None
        self._next_sample_s = 0.0
        self.last_sample: tuple[float, float] = (-math.inf, math.nan)
        self.stale_after_s = math.inf
        self.fault_after_s = math.inf
        self.fault_kind = "invalid"
        # RMS of P2 over [-1, 1] is 1/sqrt(5): the bow's RMS over the fit range is the RMSE.
        self._bow_amp = cfg.tilt_fit_rmse * math.sqrt(5.0)

    def static_ratio(self, normal_force_n: float, deformation_mm: float) -> float:
        """True (noiseless, settled) ``I/I0`` of the pad: the seed's line plus its bow."""
        c = self.cfg
        tilt_deg = abs(math.degrees(_tilt_rad_scalar(deformation_mm, c.pad_height_mm)))
        line = c.tilt_slope_per_deg * tilt_deg + c.tilt_offset
        lo, hi = c.tilt_fit_deg
        u = min(max((tilt_deg - 0.5 * (lo + hi)) / (0.5 * (hi - lo)), -1.0), 1.0)
        t = (line + self._bow_amp * 0.5 * (3.0 * u * u - 1.0)) / c.tilt_offset
        n = 1.0 - c.force_slope_per_n * max(normal_force_n, 0.0)
        return max(n * t, 0.0)

    def advance(
        self, t_s: float, dt_s: float, normal_force_n: float, deformation_mm: float
    ) -> None:
        """Move the optical response on to ``t_s`` and take a board sample when one is due."""
        target = self.static_ratio(normal_force_n, deformation_mm)
        if self._y is None:
            self._y = target
        else:
            self._y += (1.0 - math.exp(-dt_s / self.tau_s)) * (target - self._y)
        if t_s + 1e-12 >= self._next_sample_s:
            self._next_sample_s += self.period_s
            if t_s >= self.stale_after_s:
                return  # the board went quiet: the last sample stays, with its old time
            value = self._y + self.cfg.noise_std * float(self.rng.standard_normal())
            # The ADC clips at full scale.
            value = min(value, self.cfg.saturation_ratio)
            if t_s >= self.fault_after_s:
                value = {
                    "invalid": math.nan,
                    "dark": 0.0,
                    "saturated": self.cfg.saturation_ratio,
                }[self.fault_kind]
            self.last_sample = (t_s, value)

    def sample(self) -> tuple[float, float]:
        """``(t_s, I/I0)`` of the newest board sample."""
        return self.last_sample
