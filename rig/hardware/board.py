"""The Arduino sensor board (photodiode + two load cells) over pyserial.

The ``$H`` / ``$F`` line protocol (NMEA-style checksums) of ``rig/firmware/PROTOCOL.md``; a
reader thread parses lines into :class:`rig.interfaces.BoardSample` so :meth:`SerialBoard.read`
never waits on the port. ``pyserial`` is imported in :meth:`SerialBoard.start`. See
docs/hardware.md, "The sensor board".
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any

from rig.config import BoardConfig, HardwareConfig
from rig.hardware.serial_port import open_serial
from rig.interfaces import BoardSample, DeviceError

log = logging.getLogger(__name__)

SEQ_MODULO = 1 << 16  # seq is a uint16 on the board
MICROS_MODULO = 1 << 32  # micros() is a uint32
#: A line longer than this without a newline is noise; the buffer is dropped to resync.
MAX_LINE_BYTES = 120
#: How long one blocking read in the reader thread may wait; bounds stop() latency.
READ_SLICE_S = 0.02
#: Bit of the hello's ``cells`` mask for the tendon load cell (HX711 channel 2).
TENDON_CELL_BIT = 4


def checksum(payload: bytes) -> int:
    """XOR of all bytes (the part between ``$`` and ``*``).

    >>> f"{checksum(b'F,1,2,3,4,5'):02X}"
    '5B'
    """
    out = 0
    for b in payload:
        out ^= b
    return out


def format_line(payload: str) -> bytes:
    """``$<payload>*HH\\r\\n``, as the firmware writes it (used by tests and tools)."""
    body = payload.encode("ascii")
    return b"$" + body + f"*{checksum(body):02X}\r\n".encode("ascii")


class LineError(ValueError):
    """A ``$`` line that is malformed or fails its checksum."""


def parse_line(line: bytes) -> list[str]:
    """Split one line (without ``\\r\\n``, starting at ``$``) into fields, checking the checksum.

    >>> parse_line(format_line("F,1,2,3,4,5").strip())
    ['F', '1', '2', '3', '4', '5']
    """
    if not line.startswith(b"$") or len(line) < 5 or line[-3:-2] != b"*":
        raise LineError(f"not a $...*HH line: {line!r}")
    body, tail = line[1:-3], line[-2:]
    try:
        want = int(tail, 16)
        text = body.decode("ascii")
    except (ValueError, UnicodeDecodeError) as exc:
        raise LineError(f"unreadable line {line!r}") from exc
    if checksum(body) != want:
        raise LineError(f"checksum {checksum(body):02X} != {want:02X} in {line!r}")
    return text.split(",")


class SerialBoard:
    """:class:`rig.interfaces.SensorBoard` reading the board's line protocol.

    Parameters
    ----------
    board
        Board settings (rate, ADC bits); used to sanity-check the hello line.
    hardware
        ``board_port``, ``board_baudrate``, ``board_start_timeout_s``.

    Notes
    -----
    ``stats`` counts ``received`` (good samples), ``corrupt`` (``$`` lines with a bad checksum or
    fields), ``missing`` (samples skipped by ``seq``, uint16 wrap handled; a corrupt line also
    shows up here, since its sample was lost), ``duplicate``, ``discarded_bytes`` (noise outside
    any ``$`` line, line terminators not counted) and ``resets`` (hello lines after the first:
    the board rebooted and its ``seq`` and ``micros`` restarted, not counted as missing).
    Opening the port flushes its input (pyserial) and resets an Uno (DTR), so the first line
    expected is the hello, about 1.6 s after :meth:`start` opens the port.
    """

    def __init__(self, board: BoardConfig, hardware: HardwareConfig) -> None:
        self._board = board
        self._hw = hardware
        self._serial: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._queue: deque[BoardSample] = deque()
        self._stats = dict.fromkeys(
            ("received", "corrupt", "missing", "duplicate", "discarded_bytes", "resets"), 0
        )
        self._last_seq: int | None = None
        self._last_sample_ns: int | None = None
        self._started_ns = 0
        self._hellos = 0
        self._error: BaseException | None = None
        self._hello_seen = threading.Event()
        self._tendon_fitted = False
        #: Fields of the last hello line (``["H", "fibercal_board", version, rate, avg_n,
        #: cells]``).
        self.hello: list[str] | None = None

    @property
    def port_name(self) -> str:
        return self._hw.board_port

    # ----------------------------------------------------------------------------------------
    def start(self) -> None:
        """Open the port, start the reader and wait for the board's first valid line.

        Raises
        ------
        DeviceError
            If the port cannot be opened, no hello arrives within
            ``hardware.board_start_timeout_s`` (wrong port, wrong baud rate, firmware missing,
            or a board that did not reset on open), or the hello reports another firmware
            version than ``board.firmware_version``.
        """
        if self._serial is not None:
            return
        self._serial = open_serial(
            "sensor board", self.port_name, self._hw.board_baudrate, READ_SLICE_S
        )
        self._started_ns = time.monotonic_ns()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="board-reader", daemon=True)
        self._thread.start()
        got_hello = self._hello_seen.wait(self._hw.board_start_timeout_s)
        error = self._error
        if got_hello and error is None:
            return
        self.stop()
        if isinstance(error, DeviceError):
            raise error
        stats = self.stats
        if stats["received"]:
            raise DeviceError(
                f"sensor board {self.port_name}: {stats['received']} samples but no hello line "
                f"within {self._hw.board_start_timeout_s} s, so its firmware version is "
                "unknown: the board did not reset when the port opened (DTR); press its reset "
                "button and start again"
            ) from error
        raise DeviceError(
            f"sensor board {self.port_name}: no valid line within "
            f"{self._hw.board_start_timeout_s} s at {self._hw.board_baudrate} baud "
            f"(stats {stats}); is fibercal_board.ino flashed and the port right?"
        ) from error

    @property
    def tendon_fitted(self) -> bool:
        """The hello reported the tendon load cell (samples carry ``tendon_force_n``)."""
        return self._tendon_fitted

    def read(self) -> list[BoardSample]:
        """All samples parsed since the last call; never blocks on the port.

        Raises
        ------
        DeviceError
            Once the queue is drained, if the reader died (board unplugged, or it rebooted into
            another firmware version).
        """
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
        if not out and self._error is not None:
            if isinstance(self._error, DeviceError):
                raise self._error
            raise DeviceError(f"sensor board {self.port_name}: {self._error}") from self._error
        return out

    @property
    def stats(self) -> dict[str, int]:
        with self._lock:
            return dict(self._stats)

    def last_sample_age_s(self) -> float:
        """Seconds since the last good sample (since :meth:`start` if none yet)."""
        ref = self._last_sample_ns if self._last_sample_ns is not None else self._started_ns
        return (time.monotonic_ns() - ref) / 1e9

    def stop(self) -> None:
        """Stop the reader and close the port; idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            if self._thread.is_alive():  # pragma: no cover - read slices are 20 ms
                log.warning("sensor board %s: reader thread did not stop", self.port_name)
            self._thread = None
        if self._serial is not None:
            try:
                self._serial.close()
            except OSError as exc:  # pragma: no cover
                log.warning("sensor board %s: close failed: %s", self.port_name, exc)
            self._serial = None

    # ----------------------------------------------------------------------------------------
    def _run(self) -> None:
        buf = bytearray()
        ser = self._serial
        while not self._stop.is_set():
            try:
                chunk = ser.read(max(1, ser.in_waiting))
            except Exception as exc:  # SerialException, OSError or TypeError on unplug
                self._error = exc
                return
            if not chunk:
                continue
            host_ns = time.monotonic_ns()
            buf.extend(chunk)
            while True:
                end = buf.find(b"\n")
                if end < 0:
                    break
                self._handle(bytes(buf[:end]).rstrip(b"\r"), host_ns)
                del buf[: end + 1]
            if len(buf) > MAX_LINE_BYTES:
                with self._lock:
                    self._stats["discarded_bytes"] += len(buf)
                buf.clear()

    def _handle(self, line: bytes, host_ns: int) -> None:
        # Resync on the last '$': anything before it is noise (or a line cut by a reset).
        start = line.rfind(b"$")
        noise = len(line) if start < 0 else start
        with self._lock:
            self._stats["discarded_bytes"] += noise
        if start < 0:
            return
        try:
            fields = parse_line(line[start:])
            if fields[0] == "H":
                self._on_hello(fields)
                if self._error is not None:
                    return
            elif fields[0] == "F":
                self._on_sample(fields, host_ns)
            else:
                raise LineError(f"unknown line type {fields[0]!r}")
        except (LineError, ValueError, IndexError) as exc:
            with self._lock:
                self._stats["corrupt"] += 1
            log.debug("sensor board %s: %s", self.port_name, exc)

    def _on_hello(self, fields: list[str]) -> None:
        if len(fields) < 3 or fields[1] != "fibercal_board":
            raise LineError(f"bad hello {fields!r}")
        want = self._board.firmware_version
        if want is not None and fields[2] != want:
            # Another protocol: its samples cannot be trusted field by field. Stop reading.
            self._error = DeviceError(
                f"sensor board {self.port_name}: firmware {fields[2]!r}, but "
                f"board.firmware_version is {want!r}: flash rig/firmware/fibercal_board "
                "(make firmware; make flash) or set board.firmware_version"
            )
            self._stop.set()
            self._hello_seen.set()
            return
        if len(fields) != 6:
            raise LineError(f"bad hello {fields!r}: expected 6 fields")
        rate_hz, avg_n, cells = float(fields[3]), int(fields[4]), int(fields[5])
        # The sketch's constants duplicate the config (it cannot read YAML): say so if they drift.
        if abs(rate_hz - self._board.rate_hz) > 0.05 * self._board.rate_hz:
            log.warning(
                "sensor board %s: firmware streams at %s Hz, board.rate_hz is %s",
                self.port_name,
                rate_hz,
                self._board.rate_hz,
            )
        if avg_n != self._board.moving_average_n:
            log.warning(
                "sensor board %s: firmware averages %d readings, board.moving_average_n is %d",
                self.port_name,
                avg_n,
                self._board.moving_average_n,
            )
        tendon = bool(cells & TENDON_CELL_BIT)
        if tendon != self._board.tendon_load_cell:
            log.warning(
                "sensor board %s: tendon load cell %s, board.tendon_load_cell is %s",
                self.port_name,
                "answers" if tendon else "does not answer",
                self._board.tendon_load_cell,
            )
        with self._lock:
            self.hello = fields
            self._tendon_fitted = tendon
            self._hellos += 1
            if self._hellos > 1:
                self._stats["resets"] += 1
            self._last_seq = None  # seq restarts at 0 after a reboot
        self._hello_seen.set()

    def _on_sample(self, fields: list[str], host_ns: int) -> None:
        if len(fields) != 7:
            raise LineError(f"expected 7 fields, got {len(fields)}")
        seq, micros, adc, fx_mn, fz_mn, ft_mn = (int(f) for f in fields[1:])
        if not (0 <= seq < SEQ_MODULO and 0 <= micros < MICROS_MODULO):
            raise LineError(f"seq {seq} or micros {micros} out of range")
        if not 0 <= adc < (1 << self._board.adc_bits):
            raise LineError(f"adc {adc} outside {self._board.adc_bits} bits")
        sample = BoardSample(
            seq=seq,
            device_time_us=micros,
            host_time_ns=host_ns,
            photodiode_counts=adc,
            force_x_n=fx_mn / 1000.0,
            force_z_n=fz_mn / 1000.0,
            tendon_force_n=ft_mn / 1000.0 if self._tendon_fitted else None,
        )
        with self._lock:
            if self._last_seq is not None:
                step = (seq - self._last_seq) % SEQ_MODULO
                if step == 0:
                    self._stats["duplicate"] += 1
                    return
                self._stats["missing"] += step - 1
            self._last_seq = seq
            self._stats["received"] += 1
            self._queue.append(sample)
            self._last_sample_ns = host_ns
