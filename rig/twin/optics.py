"""Light through the fibre tendon: bend, stretch and pinch losses, viscoelastic lag, LED drift.

``T = coupling(t) * prod_j T_bend(r_j) * T_stretch(s) * T_pinch(F)``; each factor, its source in
the thesis and the lag: docs/twin.md, "Light through the fibre".
"""

from __future__ import annotations

import math

import numpy as np

from rig.twin.config import TwinLed, TwinOptics


def bend_radius_mm(theta_rad: np.ndarray, arc_mm: np.ndarray) -> np.ndarray:
    """Eq. 34 in radians: ``r = l_A / theta`` (infinite when straight)."""
    th = np.maximum(np.abs(np.asarray(theta_rad, dtype=np.float64)), 1e-12)
    return np.asarray(arc_mm, dtype=np.float64) / th


def bend_transmission(theta_rad: np.ndarray, cfg: TwinOptics) -> np.ndarray:
    """Product over joints of the bend transmission, any leading shape ``(..., 3)``."""
    arc = np.asarray(cfg.bend_arc_mm.as_tuple())
    ratio = cfg.bend_ref_radius_mm / bend_radius_mm(theta_rad, arc)
    log_t = math.log1p(-cfg.bend_loss_at_ref) * ratio**cfg.bend_exponent
    return np.exp(np.sum(log_t, axis=-1))


def stretch_reference_strain(cfg: TwinOptics) -> float:
    """Figure 52's reference strain: its elongation over its sample's length."""
    return cfg.stretch_ref_elongation_mm / cfg.stretch_ref_sample_mm


def stretch_transmission(
    strain: np.ndarray | float, cfg: TwinOptics, poisson_ratio: float
) -> np.ndarray:
    """``1 - loss_ref * (nu e / (nu e_ref)) ** q`` on the axial strain ``e``, floored at zero.

    The loss follows the transverse strain ``nu e`` (eq. 35); with the law through Figure 52's
    one point ``nu`` sets the fibre's narrowing (:func:`transverse_strain`), not the loss.
    """
    e_t = transverse_strain(np.maximum(np.asarray(strain, dtype=np.float64), 0.0), poisson_ratio)
    ref = transverse_strain(stretch_reference_strain(cfg), poisson_ratio)
    loss = cfg.stretch_loss_at_ref * (e_t / ref) ** cfg.stretch_exponent
    return np.clip(1.0 - loss, 0.0, 1.0)


def transverse_strain(strain: np.ndarray | float, poisson_ratio: float) -> np.ndarray | float:
    """Eq. 35: the fibre narrows by ``nu`` times its axial strain (a positive fraction)."""
    return poisson_ratio * strain


def pinch_transmission(
    force_n: np.ndarray | float, surface: str, mcp_deg: np.ndarray | float, cfg: TwinOptics
) -> np.ndarray:
    """``1 - slope(surface) * (1 + gain * theta_mcp) * F``, floored at zero."""
    slope = getattr(cfg.pinch_loss_per_n, surface) if surface in ("soft", "hard") else 0.0
    gain = 1.0 + cfg.pinch_posture_gain_per_deg * np.asarray(mcp_deg, dtype=np.float64)
    return np.clip(1.0 - slope * gain * np.asarray(force_n, dtype=np.float64), 0.0, 1.0)


class LedCoupling:
    """Session coupling of LED to fibre, drifting as an Ornstein-Uhlenbeck process in log space."""

    def __init__(self, cfg: TwinLed, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.base = float(rng.uniform(cfg.coupling[0], cfg.coupling[1]))
        self.log_dev = 0.0

    def step(self, dt_s: float) -> float:
        """Advance by ``dt_s``; return the coupling now."""
        c = self.cfg
        if c.drift_enabled and c.drift_per_sqrt_s > 0:
            a = math.exp(-dt_s / c.drift_tau_s)
            # Exact OU update: stationary sigma = drift * sqrt(tau / 2).
            sd = c.drift_per_sqrt_s * math.sqrt(c.drift_tau_s / 2.0 * (1.0 - a * a))
            self.log_dev = a * self.log_dev + sd * float(self.rng.standard_normal())
        return self.base * math.exp(self.log_dev)


class Optics:
    """Transmission of the fibre over time, with the viscoelastic state it carries."""

    def __init__(
        self,
        cfg: TwinOptics,
        rng: np.random.Generator,
        bend_scale: float = 1.0,
        poisson_ratio: float = 0.4,
    ) -> None:
        self.cfg = cfg
        self._nu = float(poisson_ratio)
        self._ref_transverse = float(transverse_strain(stretch_reference_strain(cfg), self._nu))
        self.led = LedCoupling(cfg.led, rng)
        self._arc = cfg.bend_arc_mm.as_tuple()
        #: The session's bend loss at the reference radius (``bend_loss_at_ref`` x scale).
        self.bend_loss_at_ref = min(max(cfg.bend_loss_at_ref * bend_scale, 0.0), 0.95)
        self._log_bend = math.log1p(-self.bend_loss_at_ref)
        self._lag_stretch: float | None = None
        self._lag_force: float | None = None

    def _lag(self, value: float, state: float | None, dt_s: float) -> tuple[float, float]:
        """Standard linear solid: ``(1 - w) x + w * lowpass(x)``; returns (output, new state)."""
        c = self.cfg
        if not c.viscoelastic_enabled:
            return value, value
        if state is None:
            state = value
        state = value + (state - value) * math.exp(-dt_s / c.viscoelastic_tau_s)
        w = c.viscoelastic_fraction
        return (1.0 - w) * value + w * state, state

    def step(
        self,
        dt_s: float,
        theta_rad: np.ndarray,
        strain: float,
        force_n: float,
        surface: str,
    ) -> dict[str, float]:
        """Advance by ``dt_s`` and return the transmission and its factors.

        ``strain`` is the fibre's mean axial strain over both tendons (stretch over length).
        """
        c = self.cfg
        coupling = self.led.step(dt_s)
        eff_strain, self._lag_stretch = self._lag(strain, self._lag_stretch, dt_s)
        eff_force, self._lag_force = self._lag(force_n, self._lag_force, dt_s)
        t_bend = t_stretch = t_pinch = 1.0
        if c.enabled:
            # Scalar forms of bend/stretch/pinch_transmission (this runs at every step).
            if c.bend_enabled:
                log_t = 0.0
                for th, arc in zip(theta_rad, self._arc, strict=True):
                    ratio = c.bend_ref_radius_mm * abs(float(th)) / arc  # r_ref / r, eq. 34
                    log_t += self._log_bend * ratio**c.bend_exponent
                t_bend = math.exp(log_t)
            if c.stretch_enabled:
                s = self._nu * max(eff_strain, 0.0) / self._ref_transverse
                t_stretch = min(max(1.0 - c.stretch_loss_at_ref * s**c.stretch_exponent, 0.0), 1.0)
            if c.pinch_enabled and surface in ("soft", "hard") and eff_force != 0.0:
                slope = getattr(c.pinch_loss_per_n, surface)
                gain = 1.0 + c.pinch_posture_gain_per_deg * math.degrees(float(theta_rad[2]))
                t_pinch = min(max(1.0 - slope * gain * eff_force, 0.0), 1.0)
        fibre = t_bend * t_stretch * t_pinch
        return {
            "led_coupling": coupling,
            "transmission_bend": t_bend,
            "transmission_stretch": t_stretch,
            "transmission_pinch": t_pinch,
            "transmission_fibre": fibre,
            "transmission": coupling * fibre,
            "strain_effective": eff_strain,
            "pinch_force_effective_n": eff_force,
        }


def photodiode_counts(volts: np.ndarray | float, adc_bits: int, vref_v: float) -> np.ndarray | int:
    """Clip to ``0..vref`` and quantise with the board's ``adc_bits`` ADC (Arduino: floor)."""
    full = (1 << adc_bits) - 1
    if isinstance(volts, float):  # the per-step path, without numpy overhead
        return min(int(min(max(volts, 0.0), vref_v) / vref_v * (full + 1)), full)
    v = np.clip(np.asarray(volts, dtype=np.float64), 0.0, vref_v)
    counts = np.minimum(np.floor(v / vref_v * (full + 1)), full).astype(np.int64)
    return int(counts) if counts.ndim == 0 else counts
