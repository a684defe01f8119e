"""The Robotiq 2F-85 driver: real pymodbus + pyserial against a pty peer with the register map."""

from __future__ import annotations

import dataclasses

import pytest

from rig.config import RigConfig
from rig.gripper import GripperCommandError, GripperError, GripperTimeout
from rig.hardware.robotiq import ACT, GTO, Robotiq2F85, decode_status, encode_command
from tests.helpers.dxl_peer import wait_until
from tests.helpers.robotiq_peer import Robotiq2F85Peer, crc16_modbus


def _driver(cfg: RigConfig, port: str) -> Robotiq2F85:
    assert cfg.gripper is not None and cfg.hardware is not None
    hw = dataclasses.replace(cfg.hardware, gripper_port=port, gripper_activate_timeout_s=2.0)
    return Robotiq2F85(cfg.gripper, hw)


def test_the_peer_crc_is_the_manuals() -> None:
    # Robotiq 2F-85 manual, Modbus RTU examples: a move request and a status read.
    move = bytes.fromhex("091003E8000306090000FFFFFF")
    assert crc16_modbus(move).to_bytes(2, "little") == bytes.fromhex("4229")
    read = bytes.fromhex("090407D00003")
    assert crc16_modbus(read).to_bytes(2, "little") == bytes.fromhex("B1CE")
    # The driver's register layout is the manual's byte layout.
    assert encode_command(ACT | GTO, 0xFF, 0xFF, 0xFF) == [0x0900, 0x00FF, 0xFFFF]


def test_activate_move_and_read_the_position(hw_cfg: RigConfig) -> None:
    with Robotiq2F85Peer() as peer, _driver(hw_cfg, peer.port) as grip:
        grip.activate()
        assert peer.action & ACT and decode_status(peer._status_registers()).activation == 3
        # Reset first, then rACT, as the manual's activation sequence.
        assert [w[0] >> 8 for w in peer.writes()[:2]] == [0, ACT]
        grip.move(40.0)
        expected = round(255 * (85.0 - 40.0) / 85.0)
        assert peer.position_request == expected
        assert peer.output[2] >> 8 == grip.speed_count == 0  # 20 mm/s: the slowest setting
        assert wait_until(lambda: abs(grip.position_mm() - 40.0) < 85.0 / 255.0, 3.0)
        # Commanded as the thesis did, a distance at a time: the counts follow.
        for d in (39.5, 39.0, 38.5):
            grip.move(d)
            assert peer.position_request == round(255 * (85.0 - d) / 85.0)
        assert grip.counts_to_distance(grip.distance_to_counts(38.5)) == pytest.approx(
            38.5, abs=85.0 / 255.0 / 2 + 1e-9
        )


def test_a_command_beyond_the_stroke_is_refused_before_anything_is_sent(
    hw_cfg: RigConfig,
) -> None:
    with Robotiq2F85Peer() as peer, _driver(hw_cfg, peer.port) as grip:
        grip.activate()
        sent = len(peer.writes())
        for bad in (90.0, -1.0, float("nan")):
            with pytest.raises(GripperCommandError, match=r"beyond the stroke \[0\.0, 85\.0\]"):
                grip.move(bad)
        assert len(peer.writes()) == sent
        assert grip.last_command_mm is None


def test_a_gripper_that_stops_answering_raises_a_timeout_naming_the_port(
    hw_cfg: RigConfig,
) -> None:
    with Robotiq2F85Peer() as peer, _driver(hw_cfg, peer.port) as grip:
        grip.activate()
        grip.move(50.0)
        peer.answering = False
        with pytest.raises(GripperTimeout, match=peer.port):
            grip.position_mm()
        with pytest.raises(GripperTimeout, match="no answer to move"):
            grip.move(49.0)
        # It comes back: the driver talks again without being reopened.
        peer.answering = True
        assert wait_until(lambda: _answers(grip), 2.0)


def _answers(grip: Robotiq2F85) -> bool:
    try:
        grip.position_mm()
    except GripperTimeout:
        return False
    return True


def test_a_gripper_fault_is_reported_by_name(hw_cfg: RigConfig) -> None:
    with Robotiq2F85Peer() as peer, _driver(hw_cfg, peer.port) as grip:
        grip.activate()
        peer.fault = 0x0E
        with pytest.raises(GripperError, match="fault 0x0E, overcurrent"):
            grip.position_mm()


def test_activation_that_never_completes_is_an_error(hw_cfg: RigConfig) -> None:
    with Robotiq2F85Peer(activation_s=60.0) as peer:
        assert hw_cfg.gripper is not None and hw_cfg.hardware is not None
        hw = dataclasses.replace(
            hw_cfg.hardware, gripper_port=peer.port, gripper_activate_timeout_s=0.2
        )
        with Robotiq2F85(hw_cfg.gripper, hw) as grip, pytest.raises(GripperError, match="gSTA 1"):
            grip.activate()


@pytest.mark.hardware
def test_real_2f85_activates_and_reports_its_position(hw_cfg: RigConfig) -> None:
    # Smoke test on the attached gripper (FIBERCAL_HARDWARE=1): activation opens and closes the
    # fingers once; nothing is commanded after it, so the jaws stay where activation left them.
    assert hw_cfg.gripper is not None and hw_cfg.hardware is not None
    with Robotiq2F85(hw_cfg.gripper, hw_cfg.hardware) as grip:
        grip.activate()
        lo, hi = hw_cfg.gripper.stroke_mm
        assert lo <= grip.position_mm() <= hi
