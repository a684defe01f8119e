"""The Dynamixel status-packet path fuzzed with hypothesis: dynamixel-sdk's parser as
:class:`rig.hardware.motors.DynamixelBus` drives it, fed damaged and arbitrary replies.

The bus runs the real dynamixel-sdk (``PacketHandler(2.0)``, ``GroupSyncRead``, ``readRx``) over
an in-memory port whose answers come from the emulated XL430s of :mod:`dxl_peer` (their control
tables and packet encoder), so each example costs microseconds instead of a serial timeout.
Properties: a damaged status packet is never taken for data; one damaged reply is absorbed by the
retry and gives the true state; replies that stay garbage raise a :class:`DeviceError` naming a
motor, never anything else, and the bus reads the true state again once the line is clean.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.config import RigConfig
from rig.hardware.dxl_link import DynamixelLink, import_sdk
from rig.hardware.motors import DynamixelBus
from rig.interfaces import DeviceError
from tests.helpers.dxl_peer import DxlPeer

REST = 2048
FUZZ = settings(
    max_examples=150,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


class MemoryPort:
    """The part of dynamixel-sdk's ``PortHandler`` a packet handler uses, in memory.

    Every instruction written is answered by ``peer`` (the emulated motors); ``damage`` may
    rewrite the answer of the next ``damaged`` instructions. A read with nothing left times out
    at once, as a real port does once its packet timeout has passed.
    """

    def __init__(self, peer: DxlPeer) -> None:
        self.peer = peer
        self.port_name = "memory"
        self.baudrate = 57600
        self.tx_time_per_byte = 1000.0 / 57600 * 10.0
        self.is_open = True
        self.is_using = False
        self.rx = bytearray()
        self.damage: Callable[[bytes], bytes] | None = None
        self.damaged = 0
        #: Replies the damage changed (two flips of one bit cancel).
        self.changed = 0

    def clearPort(self) -> None:
        self.rx.clear()

    def closePort(self) -> None:
        self.is_open = False

    def writePort(self, packet: list[int]) -> int:
        self.peer._buf.extend(bytes(packet))
        reply = b"".join(self.peer._parse())
        if self.damage is not None and self.damaged > 0 and reply:
            self.damaged -= 1
            damaged = self.damage(reply)
            self.changed += damaged != reply
            reply = damaged
        self.rx.extend(reply)
        return len(packet)

    def readPort(self, length: int) -> list[int]:
        length = max(0, length)
        out = list(self.rx[:length])
        del self.rx[:length]
        return out

    def getBytesAvailable(self) -> int:
        return len(self.rx)

    def setPacketTimeout(self, packet_length: int) -> None:
        pass

    def setPacketTimeoutMillis(self, msec: float) -> None:
        pass

    def isPacketTimeout(self) -> bool:
        return not self.rx


@pytest.fixture
def bus_and_port(hw_cfg: RigConfig):
    assert hw_cfg.hardware is not None
    hw = dataclasses.replace(hw_cfg.hardware, motor_retries=1)
    # The peer's thread is not started: its tables stand still (no motion, no clock) and
    # answer only through the memory port.
    peer = DxlPeer(start_position=REST)
    try:
        port = MemoryPort(peer)
        link = DynamixelLink(hw)
        link.sdk, link.port, link.packet = import_sdk(), port, import_sdk().PacketHandler(2.0)
        bus = DynamixelBus(hw_cfg.motor, hw, link=link)
        bus.start()
        # Distinct values in each motor's state, so a packet of the wrong motor shows.
        peer.set(1, 132, 4, REST + 37)
        peer.set(2, 132, 4, REST - 21)
        peer.set(1, 126, 2, 120)
        peer.set(2, 126, 2, 65536 - 45)
        peer.set(1, 120, 2, 1234)
        yield bus, port, hw
        port.damage = None
        bus.stop()
    finally:
        for fd in (peer.master_fd, peer.slave_fd):
            os.close(fd)


def _true_state(bus: DynamixelBus, hw) -> tuple[int, int, int, int, int]:
    return (
        1234,
        37 * hw.flexor_take_up_sign,
        -21 * hw.extensor_release_sign,
        120,
        -45,
    )


def _state(s) -> tuple[int, int, int, int, int]:
    return (s.device_time_ms, s.flexor_ticks, s.extensor_ticks, s.flexor_load, s.extensor_load)


def _flip(reply: bytes, flips: list[tuple[int, int]]) -> bytes:
    out = bytearray(reply)
    for pos, mask in flips:
        out[pos % len(out)] ^= mask
    return bytes(out)


flips = st.lists(st.tuples(st.integers(0, 10_000), st.integers(1, 255)), min_size=1, max_size=4)


@FUZZ
@given(flips=flips)
def test_one_damaged_status_reply_is_retried_into_the_true_state(bus_and_port, flips) -> None:
    bus, port, hw = bus_and_port
    retries, changed = bus.stats["retries"], port.changed
    port.damage, port.damaged = (lambda r: _flip(r, flips)), 1
    state = bus.read_state()
    assert _state(state) == _true_state(bus, hw)  # never the damaged bytes' values
    assert bus.stats["retries"] == retries + (port.changed - changed)


@FUZZ
@given(
    kind=st.sampled_from(["flips", "bytes", "truncated", "extra"]),
    flips=flips,
    junk=st.binary(min_size=0, max_size=120),
    cut=st.integers(0, 40),
)
def test_persistent_garbage_raises_a_device_error_naming_a_motor(
    bus_and_port, kind, flips, junk, cut
) -> None:
    bus, port, hw = bus_and_port

    def damage(reply: bytes) -> bytes:
        if kind == "flips":
            return _flip(reply, flips)
        if kind == "bytes":
            return junk
        if kind == "truncated":
            return reply[: cut % len(reply)]
        return junk + _flip(reply, flips)  # noise before a damaged packet

    port.damage, port.damaged = damage, 2  # the first try and its retry
    try:
        state = bus.read_state()
    except DeviceError as exc:
        assert "motor 1 (flexor)" in str(exc) or "motor 2 (extensor)" in str(exc), str(exc)
    else:  # garbage that happens to leave a whole packet of each motor: then it is the truth
        assert _state(state) == _true_state(bus, hw)
    port.damage = None
    assert _state(bus.read_state()) == _true_state(bus, hw)  # the bus is usable again


def test_memory_port_speaks_the_peer_exactly(bus_and_port) -> None:
    bus, _port, hw = bus_and_port
    assert _state(bus.read_state()) == _true_state(bus, hw)
    assert bus.stats["retries"] == 0
