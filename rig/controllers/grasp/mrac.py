"""Model reference adaptive control with the integral reference term (thesis ch. II, eqs. 6-17).

Numpy-free (plain floats: one scalar state). The reference model of eq. 7 driven by the integral
of the slip, the control of eq. 8 and the adaptive laws of eq. 17 written for either sign of
``b``; gains by explicit Euler at the controller's period, the reference model semi-implicitly.
The equations, and why ``sgn(b)`` keeps the thesis's proof: docs/controllers.md,
"Anti-slip grasping and the tactile pad" (MRAC).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class MRACGains:
    """Reference model, adaptation rates and initial gains of one MRAC.

    Attributes
    ----------
    a_m, b_m
        Reference model (eq. 7); ``a_m < 0``.
    gamma
        Adaptation rates ``(gamma_1, gamma_2, gamma_3)`` for ``k_x``, ``k_I``, ``Theta_hat``.
    k_x0, k_i0, theta0
        Initial adaptive gains (Table 3: ``k_x(0) = -0.7619``).
    b_sign
        Sign of the plant's input gain ``b`` (the one thing MRAC must know).
    dead_zone
        Adaptation pauses while ``|e|`` is below this (robust MRAC against sensor noise; 0 for
        the thesis's noiseless simulation).
    """

    a_m: float
    b_m: float
    gamma: tuple[float, float, float]
    k_x0: float = 0.0
    k_i0: float = 0.0
    theta0: float = 0.0
    b_sign: int = 1
    dead_zone: float = 0.0

    def __post_init__(self) -> None:
        if not self.a_m < 0:
            raise ValueError(f"MRAC: a_m must be < 0 (a stable reference model), got {self.a_m}")
        if self.b_sign not in (-1, 1):
            raise ValueError(f"MRAC: b_sign must be -1 or 1, got {self.b_sign}")
        if len(self.gamma) != 3 or min(self.gamma) <= 0:
            raise ValueError(f"MRAC: gamma must be three rates > 0, got {self.gamma}")
        if self.dead_zone < 0:
            raise ValueError(f"MRAC: dead_zone must be >= 0, got {self.dead_zone}")


def matched_reference(a: float, b: float, k_x: float, k_i: float) -> tuple[float, float]:
    """Eq. 11: the reference model ``(a_m, b_m) = (a + b k_x, b k_I)`` of nominal gains.

    Examples
    --------
    Table 3's plant (``a = -1.5``, ``b = 2.1``) with ``k_x = -0.7619``:

    >>> a_m, b_m = matched_reference(-1.5, 2.1, -0.7619, 0.0)
    >>> round(a_m, 4), b_m
    (-3.1, 0.0)
    """
    return a + b * k_x, b * k_i


class ReferenceModel:
    """Eq. 7 with its integral state, driven by the measured slip: ``x_m' = a_m x_m + b_m x_I``.

    The MRAC runs one inside; the grasp checks run one beside every controller (MRAC, slip
    compensation, none) to score how closely each makes the slip follow it.

    Examples
    --------
    >>> ref = ReferenceModel(a_m=-2.0, b_m=0.0, x0=1.0)
    >>> ref.observe(1.0), round(ref.advance(0.5), 3)  # e = 0, then x_m relaxes towards 0
    (0.0, 0.5)
    """

    def __init__(self, a_m: float, b_m: float, x0: float) -> None:
        if not a_m < 0:
            raise ValueError(f"ReferenceModel: a_m must be < 0, got {a_m}")
        self.a_m = a_m
        self.b_m = b_m
        self.x_prev = float(x0)
        self.x_m = float(x0)
        self.x_i = 0.0

    def observe(self, x: float) -> float:
        """Take measurement ``x``: update ``x_I`` (``x_I' = -x'``, exactly) and return ``e``."""
        self.x_i -= x - self.x_prev
        self.x_prev = x
        return x - self.x_m

    def advance(self, dt_s: float) -> float:
        """Move ``x_m`` on by ``dt_s`` (implicit in ``a_m``: stable for any period)."""
        self.x_m = (self.x_m + dt_s * self.b_m * self.x_i) / (1.0 - dt_s * self.a_m)
        return self.x_m


class MRAC:
    """The adaptive controller's state; one :meth:`step` per control period.

    Parameters
    ----------
    gains
        :class:`MRACGains`.
    x0
        First measurement of the state; the reference model starts there (``e(0) = 0``) and the
        integral state at 0.

    Examples
    --------
    >>> ctl = MRAC(MRACGains(a_m=-3.1, b_m=0.0, gamma=(10.5, 10.5, 10.5), k_x0=-0.7619), x0=1e-3)
    >>> round(ctl.step(1e-3, dt_s=1e-3) * 1e3, 4)  # u = k_x x at the start, in mm
    -0.7619
    """

    def __init__(self, gains: MRACGains, x0: float) -> None:
        self.gains = gains
        self.ref = ReferenceModel(gains.a_m, gains.b_m, x0)
        self.k_x = gains.k_x0
        self.k_i = gains.k_i0
        self.theta = gains.theta0
        self.e = 0.0

    @property
    def x_m(self) -> float:
        """The reference model's state."""
        return self.ref.x_m

    @property
    def x_i(self) -> float:
        """The integral state ``x_I`` (minus the slip since the start)."""
        return self.ref.x_i

    def command(self, x: float) -> float:
        """Eq. 8 with the current gains: ``u = k_x x + k_I x_I + Theta_hat``."""
        return self.k_x * x + self.k_i * self.x_i + self.theta

    def step(self, x: float, dt_s: float, adapt: bool = True) -> float:
        """Take measurement ``x``, update the integral state, gains and reference; return ``u``.

        Parameters
        ----------
        x
            The measured state (slip) now.
        dt_s
            Time since the previous step.
        adapt
            ``False`` freezes the gains this step (the caller does so while its command is
            clamped, so the gains do not wind up against a limit they cannot pass).
        """
        if not math.isfinite(x):
            raise ValueError(f"MRAC.step: state must be finite, got {x}")
        g = self.gains
        self.e = e = self.ref.observe(x)
        if adapt and abs(e) > g.dead_zone:
            s = -g.b_sign * dt_s * e
            self.k_x += g.gamma[0] * s * x
            self.k_i += g.gamma[1] * s * self.x_i
            self.theta += g.gamma[2] * s
        u = self.command(x)
        self.ref.advance(dt_s)
        return u
