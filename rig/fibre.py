"""The fibre tendon's elasticity: stretch from tension through the tensile test's ``E(F)``.

A secant modulus linear in the tension between the thesis's two measured points (168.52 to
109.90 MPa over 0-5 N, ch. V 3), inverted in closed form, with the strain's narrowing (eq. 35)
that the stretch loss of light follows (:mod:`rig.twin.optics`). Scalar floats: the finger's
statics call these in their inner loop. The law and its numbers: docs/design.md, "The fibre
tendon".
"""

from __future__ import annotations

import math

from rig.config import TendonFibre


class FibreTendon:
    """Tension-stretch law of one tendon of ``fibre`` (both directions and the tangent)."""

    def __init__(self, fibre: TendonFibre) -> None:
        self.length_mm = float(fibre.length_mm)
        self.area_mm2 = math.pi * (float(fibre.diameter_mm) / 2.0) ** 2
        self.e_lo, self.e_hi = (float(v) for v in fibre.young_modulus_mpa)
        self.f_lo, self.f_hi = (float(v) for v in fibre.modulus_force_n)
        span = self.f_hi - self.f_lo
        self.slope = (self.e_hi - self.e_lo) / span if span > 0 else 0.0
        self.poisson_ratio = float(fibre.poisson_ratio)
        a, length = self.area_mm2, self.length_mm
        # Stretch at the two ends of the tested range (N / MPa / mm^2 * mm = mm).
        self.stretch_lo_mm = self.f_lo * length / (a * self.e_lo)
        self.stretch_hi_mm = self.f_hi * length / (a * self.e_hi)
        self._c = self.e_lo - self.slope * self.f_lo
        e_hi = self.stretch_hi_mm
        #: Tangent stiffness at the top of the tested range, carried on beyond it, N/mm.
        self.stiffness_hi_n_per_mm = a * self._c * length / (length - e_hi * a * self.slope) ** 2

    def modulus_mpa(self, force_n: float) -> float:
        """Secant modulus ``E(F)``, MPa (inside the tested range: the thesis's line)."""
        if force_n > self.f_hi:
            return force_n * self.length_mm / (self.area_mm2 * self.stretch_mm(force_n))
        f = max(force_n, self.f_lo)
        return self.e_lo + self.slope * (f - self.f_lo)

    def stretch_mm(self, force_n: float) -> float:
        """Elongation under ``force_n`` (0 when slack), mm."""
        if force_n <= 0.0:
            return 0.0
        if force_n > self.f_hi:
            return self.stretch_hi_mm + (force_n - self.f_hi) / self.stiffness_hi_n_per_mm
        return force_n * self.length_mm / (self.area_mm2 * self.modulus_mpa(force_n))

    def strain(self, force_n: float) -> float:
        """Axial strain under ``force_n``."""
        return self.stretch_mm(force_n) / self.length_mm

    def tension_n(self, stretch_mm: float) -> float:
        """Tension that stretches the tendon ``stretch_mm`` (0 when slack), N."""
        e = stretch_mm
        if e <= 0.0:
            return 0.0
        a, length = self.area_mm2, self.length_mm
        if e <= self.stretch_lo_mm:
            return e * a * self.e_lo / length
        if e <= self.stretch_hi_mm:
            return e * a * self._c / (length - e * a * self.slope)
        return self.f_hi + (e - self.stretch_hi_mm) * self.stiffness_hi_n_per_mm

    def stiffness_n_per_mm(self, stretch_mm: float) -> float:
        """Tangent ``dF/de`` at ``stretch_mm`` (0 when slack), N/mm."""
        e = stretch_mm
        if e <= 0.0:
            return 0.0
        a, length = self.area_mm2, self.length_mm
        if e <= self.stretch_lo_mm:
            return a * self.e_lo / length
        if e <= self.stretch_hi_mm:
            return a * self._c * length / (length - e * a * self.slope) ** 2
        return self.stiffness_hi_n_per_mm
