"""Test helper: emulated XL430s speaking Dynamixel Protocol 2.0 on a pseudo-terminal.

The driver under test opens ``peer.port`` with the real dynamixel-sdk and pyserial; a thread
answers on the pty master byte for byte as the motors would (PING, READ, WRITE, SYNC_READ,
SYNC_WRITE, CRC-16 and byte stuffing written here independently of the SDK), with faults to
inject and the twin's present-load model: see :class:`DxlPeer`.
"""

from __future__ import annotations

import contextlib
import os
import termios
import time
from collections.abc import Callable

import numpy as np

from rig.twin.present_load import PresentLoad, PresentLoadParams
from tests.helpers.pty_peer import PtyPeer

INST_PING, INST_READ, INST_WRITE, INST_STATUS = 0x01, 0x02, 0x03, 0x55
INST_SYNC_READ, INST_SYNC_WRITE = 0x82, 0x83
BROADCAST = 0xFE
ERR_INSTRUCTION, ERR_CRC, ERR_ACCESS = 0x02, 0x03, 0x07
HEADER = b"\xff\xff\xfd\x00"
MODEL_XL430 = 1060
TABLE_SIZE = 147


def wait_until(condition: Callable[[], bool], timeout_s: float = 1.0) -> bool:
    """Poll ``condition`` until true or ``timeout_s`` passes (a sync write gets no reply)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
    return True


def crc16(data: bytes) -> int:
    """Dynamixel CRC-16 (IBM/ANSI polynomial 0x8005, MSB first, initial value 0)."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` in instruction + parameters."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and out[-3:-1] == b"\xff\xff" and len(out) >= 3:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Remove the ``FD`` that follows ``FF FF FD`` (inverse of :func:`stuff`)."""
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if out[-3:] == b"\xff\xff\xfd" and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1  # skip the stuffing byte
        i += 1
    return bytes(out)


def packet(dxl_id: int, instruction: int, params: bytes, *, corrupt: bool = False) -> bytes:
    body = stuff(bytes([instruction]) + params)
    length = len(body) + 2
    head = HEADER + bytes([dxl_id, length & 0xFF, length >> 8]) + body
    crc = crc16(head) ^ (0xFFFF if corrupt else 0)
    return head + crc.to_bytes(2, "little")


class DxlPeer(PtyPeer):
    """Two XL430 control tables behind a pty; use as a context manager.

    Packets: header ``FF FF FD 00``, id, length, instruction, parameters, CRC-16 (poly 0x8005)
    and byte stuffing (``FF FF FD`` -> ``FF FF FD FD``). With torque on, Present Position moves
    toward Goal Position at the Profile Velocity. ``answering = False`` simulates an unplugged
    cable; ``corrupt_next = n`` spoils the CRC of the next ``n`` status packets;
    ``fault_rates`` spoils (``"crc"``) or withholds (``"timeout"``) replies with a seeded
    probability, counted in ``faults``. ``baudrate`` is the rate the motors were set to: a host
    opening the pty at another rate gets no answer (on a real bus its bytes would be garbage).
    With ``present_load`` the Present Load register (126) follows the twin's model
    (:mod:`rig.twin.present_load`) of the true load set in ``true_load_units[id]``.
    """

    def __init__(
        self,
        ids: tuple[int, ...] = (1, 2),
        start_position: int = 2048,
        *,
        baudrate: int | None = None,
        present_load: PresentLoadParams | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__("dxl-peer")
        self.baudrate = baudrate
        self._rng = np.random.default_rng(seed)
        #: True load per motor (0.1 % of stall), what the current balances; tests set it.
        self.true_load_units: dict[int, float] = dict.fromkeys(ids, 0.0)
        self.loads: dict[int, PresentLoad] = {}
        if present_load is not None:
            offsets = present_load.offset_units * self._rng.standard_normal(len(ids))
            self.loads = {
                i: PresentLoad(present_load, float(o)) for i, o in zip(ids, offsets, strict=True)
            }
        self.tables: dict[int, bytearray] = {}
        for dxl_id in ids:
            t = bytearray(TABLE_SIZE)
            t[0:2] = MODEL_XL430.to_bytes(2, "little")
            t[6] = 46  # firmware version
            t[7] = dxl_id
            t[11] = 3  # operating mode: position
            t[132:136] = start_position.to_bytes(4, "little", signed=True)
            t[116:120] = t[132:136]
            self.tables[dxl_id] = t
        self.corrupt_next = 0
        #: Probability per status packet of a bad CRC (``"crc"``) or no reply (``"timeout"``).
        self.fault_rates: dict[str, float] = {"crc": 0.0, "timeout": 0.0}
        self.faults: dict[str, int] = {"crc": 0, "timeout": 0}
        self._fault_rng = np.random.default_rng(seed + 1)
        self._faulted = False
        #: Every instruction received: ``(id, instruction, params)``.
        self.received: list[tuple[int, int, bytes]] = []
        self._t0 = time.monotonic()
        self._last_motion = self._t0

    # -- control-table access for assertions ----------------------------------------------
    def get(self, dxl_id: int, address: int, size: int, signed: bool = False) -> int:
        with self.lock:
            raw = bytes(self.tables[dxl_id][address : address + size])
        return int.from_bytes(raw, "little", signed=signed)

    def set(self, dxl_id: int, address: int, size: int, value: int) -> None:
        with self.lock:
            self.tables[dxl_id][address : address + size] = value.to_bytes(
                size, "little", signed=value < 0
            )

    def instructions(self, instruction: int) -> list[tuple[int, bytes]]:
        with self.lock:
            return [(i, p) for i, ins, p in self.received if ins == instruction]

    # -- lifecycle --------------------------------------------------------------------------
    def unplug(self) -> None:
        """Pull the cable: stop answering and close the master, so the host's I/O fails."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        with contextlib.suppress(OSError):
            os.close(self.master_fd)

    def _accepts(self) -> bool:
        # At the wrong rate the bytes are framing garbage: no motor recognises a packet.
        if self.baudrate is None:
            return True
        speed = termios.tcgetattr(self.master_fd)[5]  # the pty carries the host's setting
        return speed == getattr(termios, f"B{self.baudrate}", None)

    # -- motion -----------------------------------------------------------------------------
    def _move(self) -> None:
        now = time.monotonic()
        dt_ms = (now - self._last_motion) * 1000.0
        self._last_motion = now
        with self.lock:
            for t in self.tables.values():
                tick = int((now - self._t0) * 1000.0) % 32768
                t[120:122] = tick.to_bytes(2, "little")
                dxl_id = t[7]
                if t[64] != 1:
                    self._update_load(t, dxl_id, 0)
                    continue
                pos = int.from_bytes(t[132:136], "little", signed=True)
                goal = int.from_bytes(t[116:120], "little", signed=True)
                pv = int.from_bytes(t[112:116], "little")
                # 0.229 rev/min per unit; 0 means "as fast as possible".
                step = dt_ms * pv * 0.229 * 4096 / 60000.0 if pv else abs(goal - pos)
                step = max(1, round(step))
                new = goal if abs(goal - pos) <= step else pos + step * (1 if goal > pos else -1)
                t[132:136] = new.to_bytes(4, "little", signed=True)
                self._update_load(t, dxl_id, (new > pos) - (new < pos))

    def _update_load(self, table: bytearray, dxl_id: int, motion_sign: int) -> None:
        model = self.loads.get(dxl_id)
        if model is None:
            return
        model.update(self.true_load_units.get(dxl_id, 0.0), motion_sign)
        value = max(-1000, min(1000, model.read(self._rng)))  # register range +-100 %
        table[126:128] = value.to_bytes(2, "little", signed=True)

    # -- protocol ---------------------------------------------------------------------------
    def _parse(self) -> list[bytes]:
        replies: list[bytes] = []
        while True:
            start = self._buf.find(HEADER)
            if start < 0:
                del self._buf[: max(0, len(self._buf) - 3)]
                return replies
            del self._buf[:start]
            if len(self._buf) < 7:
                return replies
            length = int.from_bytes(self._buf[5:7], "little")
            total = 7 + length
            if len(self._buf) < total:
                return replies
            pkt = bytes(self._buf[:total])
            del self._buf[:total]
            dxl_id = pkt[4]
            if crc16(pkt[:-2]) != int.from_bytes(pkt[-2:], "little"):
                if dxl_id in self.tables:
                    replies.append(self._status(dxl_id, ERR_CRC))
                continue
            body = unstuff(pkt[7:-2])
            instruction, params = body[0], body[1:]
            with self.lock:
                self.received.append((dxl_id, instruction, params))
            replies.extend(self._faulty(self._handle(dxl_id, instruction, params)))

    def _faulty(self, replies: list[bytes]) -> list[bytes]:
        """``replies`` after the seeded faults: one draw per answered instruction (the host's
        transactions are sequential, so the faults are reproducible), and never two in a row,
        so one retry always gets through."""
        if not replies or self._faulted:
            self._faulted = False
            return replies
        draw = self._fault_rng.random()
        if draw < self.fault_rates["timeout"]:
            self.faults["timeout"] += 1
            self._faulted = True
            return []  # no motor answers this one
        if draw < self.fault_rates["timeout"] + self.fault_rates["crc"]:
            self.faults["crc"] += 1
            self._faulted = True
            first = bytearray(replies[0])
            first[-1] ^= 0xFF
            return [bytes(first), *replies[1:]]
        return replies

    def _status(self, dxl_id: int, error: int = 0, params: bytes = b"") -> bytes:
        with self.lock:
            if self.tables[dxl_id][70]:
                error |= 0x80  # alert bit: a Hardware Error Status bit is set
        corrupt = self.corrupt_next > 0
        if corrupt:
            self.corrupt_next -= 1
        return packet(dxl_id, INST_STATUS, bytes([error]) + params, corrupt=corrupt)

    def _handle(self, dxl_id: int, instruction: int, params: bytes) -> list[bytes]:
        targets = list(self.tables) if dxl_id == BROADCAST else [dxl_id]
        targets = [i for i in targets if i in self.tables]
        if instruction == INST_PING:
            return [self._status(i, 0, bytes(self.tables[i][0:2]) + bytes([46])) for i in targets]
        if instruction == INST_READ and dxl_id in self.tables:
            addr, size = (
                int.from_bytes(params[0:2], "little"),
                int.from_bytes(params[2:4], "little"),
            )
            with self.lock:
                data = bytes(self.tables[dxl_id][addr : addr + size])
            return [self._status(dxl_id, 0, data)]
        if instruction == INST_WRITE and dxl_id in self.tables:
            addr, data = int.from_bytes(params[0:2], "little"), params[2:]
            with self.lock:
                table = self.tables[dxl_id]
                # EEPROM (below Torque Enable) is locked while torque is on, as on the real motor.
                if addr < 64 and table[64] == 1:
                    locked = True
                else:
                    locked = False
                    table[addr : addr + len(data)] = data
            return [self._status(dxl_id, ERR_ACCESS if locked else 0)]
        if instruction == INST_SYNC_READ:
            addr, size = (
                int.from_bytes(params[0:2], "little"),
                int.from_bytes(params[2:4], "little"),
            )
            out = []
            for i in params[4:]:
                if i in self.tables:
                    with self.lock:
                        data = bytes(self.tables[i][addr : addr + size])
                    out.append(self._status(i, 0, data))
            return out
        if instruction == INST_SYNC_WRITE:
            addr, size = (
                int.from_bytes(params[0:2], "little"),
                int.from_bytes(params[2:4], "little"),
            )
            rest = params[4:]
            with self.lock:
                for k in range(0, len(rest) - size, size + 1):
                    i = rest[k]
                    if i in self.tables:
                        self.tables[i][addr : addr + size] = rest[k + 1 : k + 1 + size]
            return []
        return [self._status(i, ERR_INSTRUCTION) for i in targets if dxl_id != BROADCAST]
