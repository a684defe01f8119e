"""Present load as an XL430 reports it: estimated from motor current, not a torque sensor.

Gear friction as a play operator, a per-session current-sense zero, read noise, whole register
steps. See docs/twin.md, "The motors and their present load".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PresentLoadParams:
    """The twin's present-load model, in load units (0.1 % of stall torque)."""

    enabled: bool
    #: Gear-train friction as a band half-width: a constant part plus a share of the load.
    deadband_units: float
    deadband_load_fraction: float
    #: Current-sense zero offset, drawn once per session and motor (1 sigma).
    offset_units: float
    #: Read noise of one present-load read (1 sigma).
    noise_units: float


class PresentLoad:
    """One motor's reported load from the true tendon load (both in load units).

    ``update`` runs at every physics step with the true load and the horn's motion sign, so the
    band's state does not depend on how often anyone reads; ``read`` adds noise and rounds.

    Examples
    --------
    >>> p = PresentLoadParams(True, 2.0, 0.1, 0.0, 0.0)
    >>> m = PresentLoad(p, offset_units=0.0)
    >>> m.update(10.0, +1)  # winding: the motor also drives the gears' friction
    >>> m.current_units
    13.0
    >>> m.update(10.0, 0)   # holding: the current stays inside the band
    >>> m.current_units
    13.0
    >>> m.update(10.0, -1)  # paying out: the friction helps
    >>> m.current_units
    7.0
    """

    def __init__(self, params: PresentLoadParams, offset_units: float) -> None:
        self.params = params
        self.offset_units = float(offset_units)
        self.current_units: float | None = None

    def update(self, true_units: float, motion_sign: int) -> None:
        """Advance the band with the true load and the horn's motion (+1 loading, -1, 0 still)."""
        p = self.params
        if not p.enabled:
            self.current_units = float(true_units)
            return
        band = p.deadband_units + p.deadband_load_fraction * abs(true_units)
        lo, hi = true_units - band, true_units + band
        if self.current_units is None:
            self.current_units = float(true_units)
        if motion_sign > 0:
            self.current_units = hi
        elif motion_sign < 0:
            self.current_units = lo
        else:
            self.current_units = min(max(self.current_units, lo), hi)

    def read(self, rng: np.random.Generator | None) -> int:
        """The register: current-based load, session offset and noise, whole units."""
        value = self.current_units if self.current_units is not None else 0.0
        p = self.params
        if not p.enabled:
            return round(value)
        noise = p.noise_units * float(rng.standard_normal()) if rng is not None else 0.0
        return round(value + self.offset_units + noise)
