"""Pace a simulated host clock on the wall clock, so the twin runs in real time as the rig does.

:class:`RealtimeClock` wraps the twin's :class:`~rig.twin.clocks.TwinClock`: ``sleep_until_ns``
really sleeps until that instant of the wall clock (mapped onto simulated time at the first
call), and simulated time then follows the wall clock, so a loop that falls behind finds itself
late exactly as on the rig. Every device keeps reading the wrapped clock, which this one moves.
Used by ``capture.realtime=true``: docs/live.md.
"""

from __future__ import annotations

import time

from rig.interfaces import Clock


class RealtimeClock:
    """Implements :class:`rig.interfaces.Clock` on top of a simulated ``clock``.

    Examples
    --------
    >>> from rig.twin.clocks import TwinClock
    >>> sim = TwinClock(start_ns=0)
    >>> clock = RealtimeClock(sim)
    >>> clock.sleep_until_ns(2_000_000)  # 2 ms of real sleep
    >>> t = clock.now_ns()
    >>> t >= 2_000_000 and sim.now_ns() == t
    True
    """

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self._offset_ns: int | None = None  # simulated minus wall time

    def _wall_ns(self) -> int:
        if self._offset_ns is None:
            self._offset_ns = self.clock.now_ns() - time.monotonic_ns()
        return time.monotonic_ns() + self._offset_ns

    def now_ns(self) -> int:
        """Simulated time, moved up to the wall clock first."""
        self.clock.sleep_until_ns(self._wall_ns())
        return self.clock.now_ns()

    def sleep_until_ns(self, t_ns: int) -> None:
        """Sleep until ``t_ns`` on the wall clock (at once if it has passed), then advance."""
        while (left_ns := int(t_ns) - self._wall_ns()) > 0:
            time.sleep(left_ns / 1e9)
        self.clock.sleep_until_ns(self._wall_ns())
