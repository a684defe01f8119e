"""Test helper: an emulated Robotiq 2F-85 speaking Modbus RTU on a pseudo-terminal.

The driver under test opens ``peer.port`` with the real pymodbus and pyserial; a thread answers
on the pty master from the gripper's register map (Robotiq 2F-85 manual), its CRC-16/MODBUS
written here independently of pymodbus: see :class:`Robotiq2F85Peer`.
"""

from __future__ import annotations

import time

from tests.helpers.pty_peer import PtyPeer

DEVICE_ID = 9
OUTPUT, INPUT = 1000, 2000


def crc16_modbus(data: bytes) -> int:
    """CRC-16/MODBUS: reflected poly 0xA001, initial 0xFFFF."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def frame(body: bytes) -> bytes:
    return body + crc16_modbus(body).to_bytes(2, "little")


class Robotiq2F85Peer(PtyPeer):
    """One 2F-85 behind a pty; use as a context manager.

    Function 16 (preset multiple registers) on the robot output registers 1000-1002 and
    function 4 (read input registers) on the robot input registers 2000-2002, CRC-16/MODBUS
    (poly 0xA001 reflected, initial 0xFFFF, low byte first); anything else gets Modbus
    exception 01 (function) or 02 (address). Activation (``rACT`` 0 -> 1) takes
    ``activation_s``, then ``gSTA`` = 3; with ``rGTO`` set the fingers move toward ``rPR`` at a
    count rate from ``rSP``; ``gOBJ`` = 3 once there. ``answering = False`` stops replying;
    ``fault`` sets ``gFLT``.
    """

    def __init__(self, position: int = 0, activation_s: float = 0.05) -> None:
        super().__init__("robotiq-peer")
        self.output = [0, 0, 0]  # robot output registers as written
        self.position = float(position)
        self.activation_s = activation_s
        self.activated_at: float | None = None
        self.fault = 0
        #: Every request received: ``(function, address, values or count)``.
        self.received: list[tuple[int, int, object]] = []
        self._last = time.monotonic()

    # -- state for assertions ---------------------------------------------------------------
    @property
    def action(self) -> int:
        return self.output[0] >> 8

    @property
    def position_request(self) -> int:
        return self.output[1] & 0xFF

    def writes(self) -> list[list[int]]:
        with self.lock:
            return [list(v) for f, _, v in self.received if f == 16]  # type: ignore[call-overload]

    # -- the gripper ------------------------------------------------------------------------
    def _activated(self) -> bool:
        return self.activated_at is not None and time.monotonic() - self.activated_at >= (
            self.activation_s
        )

    def _move(self) -> None:
        now = time.monotonic()
        dt = now - self._last
        self._last = now
        with self.lock:
            act = self.action
            if not act & 0x01:
                self.activated_at = None
                return
            if self.activated_at is None:
                self.activated_at = now
            if not (act & 0x08 and self._activated()):
                return
            target = self.position_request
            speed = self.output[2] >> 8
            rate = 60.0 + 4.0 * speed  # counts/s (20-150 mm/s over 255 counts of 85 mm)
            step = rate * dt
            if abs(target - self.position) <= step:
                self.position = float(target)
            else:
                self.position += step if target > self.position else -step

    def _status_registers(self) -> list[int]:
        act = self.action
        sta = 3 if self._activated() else (1 if act & 0x01 else 0)
        at = round(self.position) == self.position_request
        obj = 3 if (act & 0x08 and at) else 0
        status = (act & 0x01) | (act & 0x08) | (sta << 4) | (obj << 6)
        return [status << 8, (self.fault << 8) | self.position_request, round(self.position) << 8]

    # -- protocol ---------------------------------------------------------------------------
    def _parse(self) -> list[bytes]:
        replies: list[bytes] = []
        while len(self._buf) >= 8:
            dev, fn = self._buf[0], self._buf[1]
            if fn == 16:
                if len(self._buf) < 7:
                    break
                total = 9 + self._buf[6]
            else:
                total = 8
            if len(self._buf) < total:
                break
            pdu = bytes(self._buf[:total])
            del self._buf[:total]
            if crc16_modbus(pdu[:-2]) != int.from_bytes(pdu[-2:], "little"):
                self._buf.clear()  # a corrupt frame: resynchronise on the next one
                break
            if dev != DEVICE_ID:
                continue
            replies.append(self._answer(fn, pdu))
        return replies

    def _answer(self, fn: int, pdu: bytes) -> bytes:
        address = int.from_bytes(pdu[2:4], "big")
        count = int.from_bytes(pdu[4:6], "big")
        with self.lock:
            if fn == 16:
                values = [int.from_bytes(pdu[7 + 2 * i : 9 + 2 * i], "big") for i in range(count)]
                self.received.append((fn, address, values))
                if address != OUTPUT or count != 3:
                    return frame(bytes([DEVICE_ID, fn | 0x80, 0x02]))
                self.output = values
                return frame(pdu[:6])
            self.received.append((fn, address, count))
            if fn == 4:
                if address != INPUT or not 1 <= count <= 3:
                    return frame(bytes([DEVICE_ID, fn | 0x80, 0x02]))
                regs = self._status_registers()[:count]
                data = b"".join(r.to_bytes(2, "big") for r in regs)
                return frame(bytes([DEVICE_ID, fn, len(data)]) + data)
            return frame(bytes([DEVICE_ID, fn | 0x80, 0x01]))
