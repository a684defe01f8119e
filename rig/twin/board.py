"""The Arduino sensor board of the twin: photodiode via a 10-bit ADC, load cells, moving average.

Samples on its own drifting clock, averaged and stamped as the firmware does. See docs/twin.md,
"The world and its clocks".
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

from rig.interfaces import BoardSample

if TYPE_CHECKING:
    from rig.twin.world import World


class MovingAverage:
    """Integer moving average of the last ``n`` ADC counts (shorter until ``n`` are in)."""

    def __init__(self, n: int) -> None:
        self._buf: deque[int] = deque(maxlen=n)
        self._sum = 0

    def push(self, counts: int) -> int:
        if len(self._buf) == self._buf.maxlen:
            self._sum -= self._buf[0]
        self._buf.append(counts)
        self._sum += counts
        return self._sum // len(self._buf)


class TwinSensorBoard:
    """:class:`rig.interfaces.SensorBoard` of the twin."""

    def __init__(self, world: World) -> None:
        self._world = world
        self._started = False
        self._received = 0
        self._seq = 0

    def start(self) -> None:
        """Open the port: samples from now on are delivered."""
        w = self._world
        w.advance_to_now()
        w.board_pending.clear()
        self._started = True

    def read(self) -> list[BoardSample]:
        """Every sample received by the host up to now, in order; never blocks."""
        if not self._started:
            return []
        w = self._world
        w.advance_to_now()
        now = w.clock.now_ns()
        pending = w.board_pending
        out: list[BoardSample] = []
        while pending and pending[0][1] <= now:
            dev_us, host_ns, counts, fx, fz, tendon = pending.popleft()
            out.append(BoardSample(self._seq, dev_us, host_ns, counts, fx, fz, tendon))
            self._seq += 1
        self._received += len(out)
        return out

    @property
    def stats(self) -> dict[str, int]:
        """``received`` so far; the twin's serial line never corrupts or drops a line."""
        return {"received": self._received, "corrupt": 0, "missing": 0}

    def stop(self) -> None:
        self._started = False
