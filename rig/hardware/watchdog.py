"""Stop the motors when the sensor stream stalls (DESIGN §8: a stalled stream stops the motors).

The capture loop can call :meth:`StallWatchdog.check` every iteration, or :meth:`start` a thread
that checks on its own, which also covers a loop stuck in a blocking call. See docs/design.md §8
and docs/reliability.md.
"""

from __future__ import annotations

import logging
import threading
from typing import Protocol

from rig.interfaces import MotorBus

log = logging.getLogger(__name__)


class AgedStream(Protocol):
    def last_sample_age_s(self) -> float: ...


class StallWatchdog:
    """Torque off the motors once the board's last sample is older than ``timeout_s``.

    Parameters
    ----------
    board
        Anything with ``last_sample_age_s()`` (:class:`rig.hardware.board.SerialBoard`).
    motors
        The bus to stop; its ``stop()`` is thread-safe and idempotent.
    timeout_s
        ``hardware.stall_timeout_s``.
    """

    def __init__(self, board: AgedStream, motors: MotorBus, timeout_s: float) -> None:
        self._board = board
        self._motors = motors
        self.timeout_s = timeout_s
        #: Set once the watchdog stopped the motors; the loop then ends the session.
        self.tripped = threading.Event()
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None

    def check(self) -> bool:
        """Stop the motors if the stream is stale; return True if the watchdog has tripped."""
        if self.tripped.is_set():
            return True
        age_s = self._board.last_sample_age_s()
        if age_s <= self.timeout_s:
            return False
        log.error(
            "sensor stream stalled for %.3f s (> %.3f s): stopping motors", age_s, self.timeout_s
        )
        try:
            self._motors.stop()
        finally:
            self.tripped.set()
        return True

    def start(self) -> None:
        """Check in a daemon thread every ``timeout_s / 5``."""
        if self._thread is not None:
            return
        self._halt.clear()
        self._thread = threading.Thread(target=self._run, name="stall-watchdog", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._halt.set()
        if self._thread is not None:
            self._thread.join(timeout=max(1.0, self.timeout_s))
            self._thread = None

    def _run(self) -> None:
        while not self._halt.wait(self.timeout_s / 5):
            if self.check():
                return
