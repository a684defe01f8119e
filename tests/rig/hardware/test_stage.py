"""SerialStage with real pyserial against the stage peer on a pty."""

from __future__ import annotations

import dataclasses
import time

import pytest

from rig.config import RigConfig
from rig.hardware.stage import SerialStage
from rig.interfaces import ContactStage, DeviceError
from tests.helpers.dxl_peer import wait_until
from tests.helpers.line_peers import StagePeer


def make_stage(cfg: RigConfig, peer: StagePeer, **hw: object) -> SerialStage:
    assert cfg.hardware is not None
    return SerialStage(cfg.stage, dataclasses.replace(cfg.hardware, stage_port=peer.port, **hw))


def test_stage_moves_reports_and_clamps(hw_cfg: RigConfig) -> None:
    with StagePeer(speed_mm_s=50.0) as peer:
        stage = make_stage(hw_cfg, peer)
        assert isinstance(stage, ContactStage)
        stage.start()
        try:
            assert stage.hello == "HELLO fibercal_stage 1.0.0"
            stage.set_surface("soft")
            stage.move_to(1.5)
            assert not stage.last_move_clamped
            assert wait_until(lambda: stage.read_state().position_mm == 1.5)
            state = stage.read_state()
            assert (state.target_mm, state.surface) == (1.5, "soft")
            assert state.device_time_ms >= 0 and state.host_time_ns <= time.monotonic_ns()
            stage.move_to(99.0)  # beyond stage.travel_mm
            assert stage.last_move_clamped
            assert stage.read_state().target_mm == hw_cfg.stage.travel_mm[1]
            with pytest.raises(ValueError, match="surface"):
                stage.set_surface("velvet")
        finally:
            stage.stop()
        assert peer.commands[0] == "HELLO?" and peer.commands[-1] == "STOP"
        assert "MOVE 1.5000" in peer.commands
        stage.stop()  # idempotent


def test_silent_stage_times_out_naming_port(hw_cfg: RigConfig) -> None:
    with StagePeer() as peer:
        stage = make_stage(hw_cfg, peer, stage_reply_timeout_s=0.2)
        stage.start()
        peer.answering = False
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match=rf"stage {peer.port}: no reply to 'POS\?'"):
            stage.read_state()
        assert time.monotonic() - t0 < 1.0
        stage.stop()
        with pytest.raises(DeviceError, match="while stopped"):
            stage.move_to(1.0)


def test_wrong_device_fails_start(hw_cfg: RigConfig) -> None:
    with StagePeer() as peer:
        peer.answering = False
        stage = make_stage(hw_cfg, peer, stage_reply_timeout_s=0.2)
        with pytest.raises(DeviceError, match="no reply to 'HELLO"):
            stage.start()
