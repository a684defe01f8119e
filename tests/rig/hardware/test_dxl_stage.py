"""The stage XL430 and the tendon motors on one emulated Dynamixel bus (real dynamixel-sdk)."""

from __future__ import annotations

import dataclasses

import pytest

from rig.config import RigConfig, load_rig_config
from rig.hardware.dxl_link import DynamixelLink
from rig.hardware.dxl_stage import DynamixelStage
from rig.hardware.motors import DynamixelBus
from rig.hardware.xl430 import (
    ADDR_OPERATING_MODE,
    ADDR_PRESENT_POSITION,
    ADDR_PROFILE_VELOCITY,
    ADDR_TORQUE_ENABLE,
    POSITION_MODE,
)
from rig.interfaces import DeviceError
from rig.twin.present_load import PresentLoadParams
from tests.helpers.dxl_peer import DxlPeer, wait_until


def _on(cfg: RigConfig, peer: DxlPeer) -> tuple[DynamixelBus, DynamixelStage]:
    assert cfg.hardware is not None
    hw = dataclasses.replace(cfg.hardware, motor_port=peer.port)
    link = DynamixelLink(hw)
    return DynamixelBus(cfg.motor, hw, link), DynamixelStage(cfg.stage, cfg.motor, hw, link)


def test_stage_and_motors_share_the_bus(hw_cfg: RigConfig) -> None:
    stage_id = hw_cfg.stage.motor_id
    assert stage_id == 3
    with DxlPeer(ids=(1, 2, stage_id)) as peer:
        motors, stage = _on(hw_cfg, peer)
        stage.start()  # Rig.start order: the stage before the motors
        motors.start()
        try:
            assert peer.get(stage_id, ADDR_OPERATING_MODE, 1) == POSITION_MODE
            assert peer.get(stage_id, ADDR_PROFILE_VELOCITY, 4) == stage.profile_velocity
            assert peer.get(stage_id, ADDR_TORQUE_ENABLE, 1) == 1
            stage.set_surface("soft")
            stage.move_to(1.5)
            motors.write_goal(40, 40)
            ticks_per_mm = hw_cfg.motor.ticks_per_rev / hw_cfg.stage.lead_screw_pitch_mm
            home = 2048
            assert wait_until(
                lambda: peer.get(stage_id, ADDR_PRESENT_POSITION, 4) == home + 1.5 * ticks_per_mm,
                5.0,
            )
            state = stage.read_state()
            assert state.position_mm == pytest.approx(1.5, abs=1e-9)
            assert (state.target_mm, state.surface) == (1.5, "soft")
            assert 0 <= state.device_time_ms < hw_cfg.stage.clock_wrap_ms
            stage.move_to(9.0)  # beyond the travel
            assert stage.last_move_clamped and stage.read_state().target_mm == 4.0
            assert motors.read_state().flexor_ticks > 0  # the motors on the same port still work
        finally:
            motors.stop()  # Rig.stop order: motors first; the port stays open for the stage
            stage.stop()
        assert [peer.get(i, ADDR_TORQUE_ENABLE, 1) for i in (1, 2, stage_id)] == [0, 0, 0]
        with pytest.raises(DeviceError, match="while stopped"):
            stage.read_state()


def test_stage_at_a_wrong_id_names_id_and_baud(hw_cfg: RigConfig) -> None:
    with DxlPeer(ids=(1, 2, 4)) as peer:
        _, stage = _on(hw_cfg, peer)
        with pytest.raises(DeviceError, match=r"no XL430 answers at ID 3 at 57600 baud"):
            stage.start()


def test_motor_bus_at_a_wrong_baud_rate(hw_cfg: RigConfig) -> None:
    with DxlPeer(ids=(1, 2, 3), baudrate=1_000_000) as peer:  # motors set to 1 Mbps
        motors, _ = _on(hw_cfg, peer)
        with pytest.raises(DeviceError, match=r"motor 1 \(flexor\).*at ID 1 at 57600 baud"):
            motors.start()


def test_present_load_follows_the_twin_model(hw_cfg: RigConfig) -> None:
    pl = load_rig_config("twin").twin.motors.present_load
    params = PresentLoadParams(
        pl.enabled, pl.deadband_units, pl.deadband_load_fraction, 0.0, pl.noise_units
    )
    with DxlPeer(ids=(1, 2, 3), present_load=params, seed=4) as peer:
        peer.true_load_units[1] = 200.0
        motors, _ = _on(hw_cfg, peer)
        motors.start()
        try:
            band = pl.deadband_units + pl.deadband_load_fraction * 200.0
            motors.write_goal(300, 0)  # the flexor winds: the current also drives gear friction
            loads = [motors.read_state().flexor_load for _ in range(20)]
            # Reads before the peer has started the move hold the true load (200 +- noise):
            # those above the band's middle are the winding ones.
            winding = [v for v in loads if v > 200 + band / 2]
            assert winding, loads
            assert all(abs(v - (200 + band)) <= 5 * pl.noise_units + 1 for v in winding)
            motors.write_goal(0, 0)  # paying out: the friction helps
            assert wait_until(lambda: motors.read_state().flexor_load < 200 - band / 2, 5.0)
        finally:
            motors.stop()
