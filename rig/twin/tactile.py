"""The twin's soft optical tactile pad (thesis ch. I-II): gap optics, normal response,
hysteresis, the 3 Hz lag, noise and board samples, numpy only.

:class:`TactileSensor` is the pad the grasping twins step; the bend of eq. 1 it shares with the
controllers' tilt line is in :mod:`rig.grasp_model`. The physics and its numbers:
docs/controllers.md, "Anti-slip grasping and the tactile pad".
"""

from __future__ import annotations

import math

import numpy as np

from rig.config import TactileConfig, TactileOpticsConfig
from rig.grasp_model import tilt_rad_scalar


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
        tilt = tilt_rad_scalar(deformation_mm, c.pad_height_mm)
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
