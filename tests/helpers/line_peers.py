"""Test helpers: pty peers for the line protocols of rig/firmware/PROTOCOL.md.

:class:`PtyPeer` owns a pseudo-terminal in raw mode; the driver opens ``peer.port`` (the slave)
with the real pyserial and the test writes or answers on the master. :class:`StagePeer` is a
thread emulating the stage controller: ``MOVE``/``POS?``/``HELLO?``/``STOP`` with a position
that ramps toward the target at a fixed speed. :class:`GarbageBoard` streams the board's lines
at 200 Hz with seeded garbage bursts in them.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty

import numpy as np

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


#: Far longer than any pause of the in-process board peer on a loaded machine.
PEER_STALL_TIMEOUT_S = 5.0


class GarbageBoard(PtyPeer):
    """The board at 200 Hz on a pty, seeded garbage bursts inserted into its byte stream."""

    def __init__(self, garbage_fraction: float, seed: int, burst_bytes: int = 8) -> None:
        super().__init__()
        self.fraction, self.burst = garbage_fraction, burst_bytes
        self.rng = np.random.default_rng(seed)
        self.sent: dict[int, bytes] = {}
        self.good_bytes = self.garbage_bytes = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> GarbageBoard:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        super().close()

    def _run(self) -> None:
        # The master reads HUP while no one has the slave open: wait for the host to open it
        # (pyserial flushes the input on open, as an Uno resets), then boot: the hello first.
        os.close(self.slave_fd)
        poller = select.poll()
        poller.register(self.master_fd, select.POLLHUP)
        while not self._stop.is_set() and poller.poll(5):
            time.sleep(0.005)
        time.sleep(0.05)
        self.write(self.hello())
        seq, t0 = 0, time.monotonic()
        while not self._stop.is_set():
            due = t0 + seq / 200.0
            time.sleep(max(0.0, due - time.monotonic()))
            payload = f"F,{seq % 65536},{(seq * 5000) % 2**32},{500 + seq % 200},{seq % 50},0,1"
            line = format_line(payload)
            self.sent[seq % 65536] = line
            out = bytearray()
            for b in line:  # a burst starts before a byte with probability fraction / burst
                if self.rng.random() < self.fraction / self.burst:
                    out += self.rng.integers(0, 256, self.burst, dtype=np.uint8).tobytes()
                    self.garbage_bytes += self.burst
                out.append(b)
            self.good_bytes += len(line)
            try:
                self.write(bytes(out))
            except OSError:
                return
            seq += 1
