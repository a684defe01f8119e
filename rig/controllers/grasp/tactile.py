"""The tactile pad's tilt line inverted: what a grasp controller makes of the pad's intensity.

A tilt line ``f(theta) = p1 theta + p2`` (the thesis's, or an exported tilt fit) inverted, from
intensity to normal force (untilted pad) and, given the normal force, to tilt and the
deformation ``z`` of eq. 1. See docs/controllers.md, "Anti-slip grasping and the tactile pad".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from rig.config import TactileConfig
from rig.grasp_model import deformation_from_tilt_mm, tilt_rad_scalar

if TYPE_CHECKING:
    from rig.controllers.grasp.tactile_fit import TactileFit


@dataclass(frozen=True)
class TactileReading:
    """What the tilt line makes of one intensity sample (``valid`` false: do not use it)."""

    deformation_mm: float
    tilt_deg: float
    valid: bool
    reason: str = ""


class TactileTiltLine:
    """A tilt line inverted: intensity ratio -> normal force, tilt, deformation.

    Parameters
    ----------
    cfg
        ``rig.tactile``.
    fit
        An exported tilt fit (:func:`rig.controllers.grasp.tactile_fit.load_tactile_fit`);
        ``None``: the thesis's line, ``rig.tactile.tilt_slope_per_deg`` / ``tilt_offset``.

    Examples
    --------
    >>> from rig.config import default_rig
    >>> cal = TactileTiltLine(default_rig().tactile)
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
        """Nominal ``I/I0`` of the tilt line (no lag, creep or noise)."""
        tilt_deg = math.degrees(tilt_rad_scalar(deformation_mm, self._l))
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
        >>> cal = TactileTiltLine(default_rig().tactile)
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
