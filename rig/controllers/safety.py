"""Safety every controller shares: command clamps, a stale/invalid-input watchdog, the result.

Numpy only. A controller clamps every command with :class:`CommandLimits` (travel and force),
feeds its feedback to :class:`InputWatchdog` every cycle and stops the actuators the first time
the watchdog trips; :class:`ControlRun` is what it returns to the runner. See
docs/controllers.md and docs/reliability.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class CommandLimits:
    """Closed interval a command must stay in (a tendon travel in mm, a force in N, ...).

    Examples
    --------
    >>> CommandLimits(-2.0, 14.0).clamp(20.0)
    (14.0, True)
    """

    low: float
    high: float

    def __post_init__(self) -> None:
        if not self.low <= self.high:
            raise ValueError(f"CommandLimits: low {self.low} is above high {self.high}")

    def clamp(self, value: float) -> tuple[float, bool]:
        """``(value inside the limits, whether it had to be moved)``; NaN maps to ``low``."""
        v = float(value)
        if math.isnan(v):
            return self.low, True
        out = min(max(v, self.low), self.high)
        return out, out != v


class InputWatchdog:
    """Trips when feedback is stale (no fresh valid sample for ``timeout_s``) or invalid.

    Parameters
    ----------
    timeout_s
        Longest acceptable time since the last valid sample.
    max_invalid
        Consecutive invalid samples tolerated before tripping (0: trip on the first).
    """

    def __init__(self, timeout_s: float, max_invalid: int = 0) -> None:
        self.timeout_s = float(timeout_s)
        self.max_invalid = int(max_invalid)
        self.last_valid_s: float | None = None
        self.n_invalid = 0
        self.reason: str | None = None

    def feed(self, t_s: float, valid: bool, reason: str = "invalid input") -> None:
        """Record one feedback sample taken at ``t_s``."""
        if valid:
            self.last_valid_s, self.n_invalid = float(t_s), 0
        else:
            self.n_invalid += 1
            if self.n_invalid > self.max_invalid and self.reason is None:
                self.reason = f"{reason} at t={t_s:.3f} s"

    def check(self, t_s: float) -> str | None:
        """The reason the watchdog tripped (it stays tripped), or ``None`` if all is well."""
        last = self.last_valid_s
        if self.reason is None and last is not None and t_s - last > self.timeout_s:
            self.reason = (
                f"stale input: no valid sample for {t_s - last:.3f} s "
                f"(> {self.timeout_s} s) at t={t_s:.3f} s"
            )
        return self.reason


@dataclass
class ControlRun:
    """What a closed-loop run returns: traces to plot, figures to check, how it ended.

    ``traces`` maps a name with its unit (``"total_deg"``, ``"force_n"``) to a 1-D array over
    ``t_s``; ``reference`` optionally pairs a trace name with its reference trace name, so the
    runner draws them on one axis.
    """

    name: str
    t_s: np.ndarray
    traces: dict[str, np.ndarray]
    metrics: dict[str, float]
    stopped_reason: str | None = None
    reference: dict[str, str] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
