"""DynamixelBus with the real dynamixel-sdk and pyserial against emulated XL430s on a pty."""

from __future__ import annotations

import dataclasses
import time

import pytest

from rig.config import RigConfig
from rig.hardware.motors import DynamixelBus
from rig.hardware.xl430 import (
    ADDR_GOAL_POSITION,
    ADDR_OPERATING_MODE,
    ADDR_PRESENT_LOAD,
    ADDR_PRESENT_POSITION,
    ADDR_PROFILE_VELOCITY,
    ADDR_TORQUE_ENABLE,
)
from rig.interfaces import DeviceError, MotorBus
from rig.kinematics import ticks_from_mm
from tests.helpers.dxl_peer import INST_WRITE, DxlPeer, crc16, stuff, unstuff, wait_until

REST = 2048


def make_bus(cfg: RigConfig, peer: DxlPeer, **hw: object) -> DynamixelBus:
    assert cfg.hardware is not None
    hardware = dataclasses.replace(cfg.hardware, motor_port=peer.port, **hw)
    return DynamixelBus(cfg.motor, hardware)


def goal(peer: DxlPeer, dxl_id: int) -> int:
    return peer.get(dxl_id, ADDR_GOAL_POSITION, 4, signed=True)


def test_crc_and_stuffing_match_the_e_manual() -> None:
    # e-manual Protocol 2.0 example: PING to id 1 is FF FF FD 00 01 03 00 01 19 4E.
    assert crc16(bytes.fromhex("FFFFFD0001030001")) == 0x4E19
    body = bytes.fromhex("03 FFFFFD 10 FFFFFD")
    assert stuff(body) == bytes.fromhex("03 FFFFFDFD 10 FFFFFDFD")
    assert unstuff(stuff(body)) == body


def test_the_adapters_latency_sets_how_long_a_reply_is_awaited(hw_cfg: RigConfig) -> None:
    # The same transaction on buses whose adapters differ by 24 ms of latency: the SDK awaits
    # its status packet twice that much longer (its transfer time is the same).
    timeouts = []
    for latency_ms in (16.0, 40.0):
        with (
            DxlPeer(start_position=REST) as peer,
            make_bus(hw_cfg, peer, motor_latency_ms=latency_ms) as bus,
        ):
            bus.read_state()
            timeouts.append(bus._port.packet_timeout)
    assert timeouts[1] - timeouts[0] == pytest.approx(48.0, abs=1e-9)
    assert timeouts[0] > 2 * 16.0 + 2.0  # plus the packet's own transfer time


def test_start_configures_in_order_and_records_rest(hw_cfg: RigConfig) -> None:
    with DxlPeer(start_position=REST) as peer, make_bus(hw_cfg, peer) as bus:
        assert isinstance(bus, MotorBus)
        assert bus.rest_ticks == {"flexor": REST, "extensor": REST}
        for dxl_id in (1, 2):
            assert peer.get(dxl_id, ADDR_OPERATING_MODE, 1) == 3
            assert peer.get(dxl_id, ADDR_PROFILE_VELOCITY, 4) == hw_cfg.motor.profile_velocity
            assert peer.get(dxl_id, ADDR_TORQUE_ENABLE, 1) == 1
        # Operating Mode is EEPROM: it must be written between torque off and torque on.
        writes = [
            (i, int.from_bytes(p[:2], "little"), p[2]) for i, p in peer.instructions(INST_WRITE)
        ]
        for dxl_id in (1, 2):
            seq = [(a, v) for i, a, v in writes if i == dxl_id]
            assert seq.index((ADDR_TORQUE_ENABLE, 0)) < seq.index((ADDR_OPERATING_MODE, 3))
            assert seq.index((ADDR_OPERATING_MODE, 3)) < seq.index((ADDR_TORQUE_ENABLE, 1))
    for dxl_id in (1, 2):
        assert peer.get(dxl_id, ADDR_TORQUE_ENABLE, 1) == 0


def test_goal_clamp_and_state_round_trip(hw_cfg: RigConfig) -> None:
    hw = hw_cfg.hardware
    assert hw is not None
    lo, hi = ticks_from_mm(hw_cfg.motor.safe_travel_mm, hw_cfg.motor)
    with DxlPeer(start_position=REST) as peer, make_bus(hw_cfg, peer) as bus:
        fs, es = hw.flexor_take_up_sign, hw.extensor_release_sign
        cmd = bus.write_goal(300, 200)
        assert (cmd.flexor_ticks, cmd.extensor_ticks, cmd.clamped) == (300, 200, False)
        assert wait_until(
            lambda: goal(peer, 1) == REST + fs * 300 and goal(peer, 2) == REST + es * 200
        )

        cmd = bus.write_goal(10_000, -10_000)
        assert cmd.clamped
        assert cmd.flexor_ticks == int(hi) and cmd.extensor_ticks == -int(-lo)
        assert wait_until(lambda: goal(peer, 1) == REST + fs * int(hi))
        assert goal(peer, 2) == REST + es * cmd.extensor_ticks

        # Present values, set in the peer's table, come back signed and relative to the rest pose.
        bus.write_goal(0, 0)
        assert wait_until(lambda: peer.get(1, ADDR_GOAL_POSITION, 4) == REST)
        peer.set(1, ADDR_TORQUE_ENABLE, 1, 0)  # freeze the emulated motion for exact values
        peer.set(2, ADDR_TORQUE_ENABLE, 1, 0)
        peer.set(1, ADDR_PRESENT_POSITION, 4, REST + hw.flexor_take_up_sign * 123)
        peer.set(2, ADDR_PRESENT_POSITION, 4, REST + hw.extensor_release_sign * 45)
        peer.set(1, ADDR_PRESENT_LOAD, 2, -250)
        peer.set(2, ADDR_PRESENT_LOAD, 2, 17)
        t0 = time.monotonic_ns()
        state = bus.read_state()
        assert (state.flexor_ticks, state.extensor_ticks) == (123, 45)
        assert (state.flexor_load, state.extensor_load) == (-250, 17)
        assert t0 <= state.host_time_ns <= time.monotonic_ns()
        assert 0 <= state.device_time_ms < 32768


def test_motors_move_toward_goal(hw_cfg: RigConfig) -> None:
    with DxlPeer(start_position=REST) as peer, make_bus(hw_cfg, peer) as bus:
        bus.write_goal(40, 40)
        deadline = time.monotonic() + 2.0
        state = bus.read_state()
        while (state.flexor_ticks, state.extensor_ticks) != (40, 40):
            assert time.monotonic() < deadline, state
            time.sleep(0.01)
            state = bus.read_state()


def test_stop_is_idempotent_and_torque_off_after_exception(hw_cfg: RigConfig) -> None:
    with DxlPeer(start_position=REST) as peer:
        bus = make_bus(hw_cfg, peer)
        with pytest.raises(RuntimeError, match="boom"), bus:
            bus.write_goal(10, 10)
            raise RuntimeError("boom")
        assert [peer.get(i, ADDR_TORQUE_ENABLE, 1) for i in (1, 2)] == [0, 0]
        bus.stop()
        bus.stop()
        with pytest.raises(DeviceError, match="while stopped"):
            bus.write_goal(0, 0)


def test_unplug_mid_session_raises_within_bounded_time(hw_cfg: RigConfig) -> None:
    with DxlPeer(start_position=REST) as peer, make_bus(hw_cfg, peer) as bus:
        bus.read_state()
        peer.answering = False
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match=rf"motor 1 \(flexor\) on {peer.port}.*no status"):
            bus.read_state()
        assert time.monotonic() - t0 < 1.0
        t0 = time.monotonic()
        bus.stop()  # torque off cannot be confirmed; stop still closes and does not raise
        assert time.monotonic() - t0 < 1.0
        assert not bus.running


def test_cable_pulled_raises_serial_error_and_stop_still_closes(hw_cfg: RigConfig) -> None:
    with DxlPeer(start_position=REST) as peer, make_bus(hw_cfg, peer) as bus:
        bus.read_state()
        peer.unplug()
        with pytest.raises(DeviceError, match=rf"on {peer.port}: (sync read state|sync write)"):
            bus.read_state()
            bus.write_goal(0, 0)
        bus.stop()
        assert not bus.running


def test_missing_motor_at_start_names_it(hw_cfg: RigConfig) -> None:
    with DxlPeer(ids=(1,), start_position=REST) as peer:
        bus = make_bus(hw_cfg, peer)
        with pytest.raises(DeviceError, match=rf"motor 2 \(extensor\) on {peer.port}: ping"):
            bus.start()
        assert not bus.running
        assert peer.get(1, ADDR_TORQUE_ENABLE, 1) == 0


def test_one_corrupt_crc_is_retried_persistent_corruption_raises(hw_cfg: RigConfig) -> None:
    with DxlPeer(start_position=REST) as peer, make_bus(hw_cfg, peer, motor_retries=1) as bus:
        peer.corrupt_next = 1
        bus.read_state()
        assert bus.stats["retries"] == 1
        peer.corrupt_next = 10
        with pytest.raises(DeviceError, match="Incorrect status packet"):
            bus.read_state()
        peer.corrupt_next = 0


def test_hardware_error_is_reported_by_name(hw_cfg: RigConfig) -> None:
    with DxlPeer(start_position=REST) as peer, make_bus(hw_cfg, peer) as bus:
        peer.set(2, 70, 1, 1 << 5)
        with pytest.raises(DeviceError, match=r"motor 2 \(extensor\).*overload"):
            bus.read_state()


def test_rest_pose_too_near_the_end_of_range_refuses_to_start(hw_cfg: RigConfig) -> None:
    with DxlPeer(start_position=4090) as peer:
        bus = make_bus(hw_cfg, peer)
        with pytest.raises(DeviceError, match="re-seat the pulley horn"):
            bus.start()
        assert [peer.get(i, ADDR_TORQUE_ENABLE, 1) for i in (1, 2)] == [0, 0]


def test_sdk_unstuffs_peer_status_and_peer_unstuffs_sdk_write(hw_cfg: RigConfig) -> None:
    import dynamixel_sdk as sdk

    with DxlPeer() as peer:
        port = sdk.PortHandler(peer.port)
        assert port.setBaudRate(57600)
        ph = sdk.PacketHandler(2.0)
        try:
            value = 0xFDFFFF00  # little-endian bytes 00 FF FF FD: must be stuffed on the wire
            assert ph.write4ByteTxRx(port, 1, 100, value) == (sdk.COMM_SUCCESS, 0)
            assert peer.get(1, 100, 4) == value
            data, result, _ = ph.read4ByteTxRx(port, 1, 100)
            assert (data, result) == (value, sdk.COMM_SUCCESS)
        finally:
            port.closePort()
