"""Test helpers: pty peers for the line protocols of rig/firmware/PROTOCOL.md.

:class:`PtyPeer` owns a pseudo-terminal in raw mode; the driver opens ``peer.port`` (the slave)
with the real pyserial and the test writes or answers on the master. :class:`StagePeer` is a
thread emulating the stage controller: ``MOVE``/``POS?``/``HELLO?``/``STOP`` with a position
that ramps toward the target at a fixed speed.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty

from rig.hardware.board import format_line


class PtyPeer:
    """A raw pty whose master end the test drives."""

    def __init__(self) -> None:
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd)
        self.port = os.ttyname(self.slave_fd)
        self.closed = False

    def write(self, data: bytes) -> None:
        os.write(self.master_fd, data)

    def write_later(self, data: bytes, delay_s: float = 0.05) -> threading.Timer:
        """Write ``data`` after ``delay_s``, e.g. the hello of a board that boots after open.

        (pyserial flushes the input when it opens the port, so earlier bytes would be lost.)
        """
        timer = threading.Timer(delay_s, lambda: self.closed or self.write(data))
        timer.daemon = True
        timer.start()
        return timer

    def line(self, payload: str) -> bytes:
        """A valid ``$payload*HH\\r\\n`` line."""
        return format_line(payload)

    def sample(self, seq: int, micros: int | None = None, adc: int = 512) -> bytes:
        micros = seq * 5000 if micros is None else micros
        return self.line(f"F,{seq},{micros},{adc},{seq * 10},{-seq * 20},{seq * 30}")

    def hello(self, rate_hz: int = 200, version: str = "2.0.0", cells: int = 7) -> bytes:
        return self.line(f"H,fibercal_board,{version},{rate_hz},4,{cells}")

    def unplug(self) -> None:
        """Close the master: the slave side then reads EOF/EIO, as when a USB cable is pulled."""
        if not self.closed:
            os.close(self.master_fd)
            self.closed = True

    def close(self) -> None:
        self.unplug()
        with contextlib.suppress(OSError):
            os.close(self.slave_fd)

    def __enter__(self) -> PtyPeer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class StagePeer(PtyPeer):
    """The stage controller: answers one line per command (PROTOCOL.md, section Stage)."""

    def __init__(self, speed_mm_s: float = 50.0) -> None:
        super().__init__()
        self.speed_mm_s = speed_mm_s
        self.position_mm = 0.0
        self.target_mm = 0.0
        self.answering = True
        self.commands: list[str] = []
        self._t0 = self._last = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stage-peer", daemon=True)

    def __enter__(self) -> StagePeer:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        assert not self._thread.is_alive(), "stage peer thread did not stop"
        super().close()

    def _run(self) -> None:
        buf = b""
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master_fd], [], [], 0.005)
            self._ramp()
            if not ready:
                continue
            try:
                buf += os.read(self.master_fd, 1024)
            except OSError:
                return
            while b"\n" in buf:
                raw, buf = buf.split(b"\n", 1)
                command = raw.strip().decode("ascii", "replace")
                self.commands.append(command)
                reply = self._reply(command)
                if self.answering:
                    os.write(self.master_fd, (reply + "\n").encode("ascii"))

    def _ramp(self) -> None:
        now = time.monotonic()
        step = self.speed_mm_s * (now - self._last)
        self._last = now
        delta = self.target_mm - self.position_mm
        self.position_mm = (
            self.target_mm
            if abs(delta) <= step
            else self.position_mm + step * (1 if delta > 0 else -1)
        )

    def _reply(self, command: str) -> str:
        words = command.split()
        if words == ["HELLO?"]:
            return "HELLO fibercal_stage 1.0.0"
        if words == ["POS?"]:
            ms = int((time.monotonic() - self._t0) * 1000)
            return f"POS {self.position_mm:.4f} {self.target_mm:.4f} {ms}"
        if len(words) == 2 and words[0] == "MOVE":
            try:
                self.target_mm = float(words[1])
            except ValueError:
                return f"ERR bad number {words[1]!r}"
            return f"OK MOVE {self.target_mm:.4f}"
        if words == ["STOP"]:
            self.target_mm = self.position_mm
            return "OK STOP"
        return f"ERR unknown command {command!r}"
