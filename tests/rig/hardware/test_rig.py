"""The assembled hardware rig, the stall watchdog on ptys, and smoke tests for the real rig."""

from __future__ import annotations

import dataclasses
import time

import pytest

from rig.config import ConfigError, RigConfig, load_rig_config, validate
from rig.hardware import MonotonicClock, make_camera, make_hardware_rig
from rig.hardware.board import SerialBoard
from rig.hardware.dxl_stage import DynamixelStage
from rig.hardware.kinect import KinectCamera
from rig.hardware.motors import DynamixelBus
from rig.hardware.stage import SerialStage
from rig.hardware.watchdog import StallWatchdog
from rig.hardware.xl430 import ADDR_TORQUE_ENABLE
from rig.interfaces import Clock, DeviceError
from tests.helpers.dxl_peer import DxlPeer
from tests.helpers.line_peers import PtyPeer


def test_make_hardware_rig_assembles_without_opening(hw_cfg: RigConfig) -> None:
    rig = make_hardware_rig(hw_cfg)
    assert rig.kind == "hardware" and rig.truth is None
    assert isinstance(rig.camera, KinectCamera) and isinstance(rig.board, SerialBoard)
    assert isinstance(rig.motors, DynamixelBus) and isinstance(rig.stage, DynamixelStage)
    assert isinstance(rig.clock, Clock)
    with pytest.raises(ValueError, match="rig=hardware"):
        make_hardware_rig(load_rig_config("twin"))


def test_twin_devices_and_serial_stage_compose(hw_cfg: RigConfig) -> None:
    from rig.twin.camera import TwinCamera
    from rig.twin.contact import TwinStage
    from rig.twin.motors import TwinMotorBus

    assert hw_cfg.hardware is not None
    hw = dataclasses.replace(hw_cfg.hardware, twin_devices=["camera", "motors", "stage"])
    rig = make_hardware_rig(dataclasses.replace(hw_cfg, hardware=hw))
    assert isinstance(rig.board, SerialBoard)  # the board stays the real driver
    assert isinstance(rig.camera, TwinCamera) and isinstance(rig.motors, TwinMotorBus)
    assert isinstance(rig.stage, TwinStage) and isinstance(rig.clock, MonotonicClock)
    hw = dataclasses.replace(hw_cfg.hardware, stage_driver="serial")
    assert isinstance(
        make_hardware_rig(dataclasses.replace(hw_cfg, hardware=hw)).stage, SerialStage
    )
    bad = dataclasses.replace(hw_cfg.hardware, twin_devices=["board"])
    with pytest.raises(ConfigError, match=r"rig\.hardware\.twin_devices: 'board' is not one of"):
        validate(dataclasses.replace(hw_cfg, hardware=bad))


def test_monotonic_clock_sleeps_until() -> None:
    clock = MonotonicClock()
    t = clock.now_ns() + 20_000_000
    clock.sleep_until_ns(t)
    assert clock.now_ns() >= t
    clock.sleep_until_ns(0)  # in the past: returns at once


def test_stalled_board_stream_turns_torque_off(hw_cfg: RigConfig) -> None:
    assert hw_cfg.hardware is not None
    with DxlPeer() as dxl, PtyPeer() as board_peer:
        hw = dataclasses.replace(
            hw_cfg.hardware, motor_port=dxl.port, board_port=board_peer.port, stall_timeout_s=0.2
        )
        board, motors = SerialBoard(hw_cfg.board, hw), DynamixelBus(hw_cfg.motor, hw)
        board_peer.write_later(board_peer.hello())
        board.start()
        motors.start()
        watchdog = StallWatchdog(board, motors, hw.stall_timeout_s)
        watchdog.start()
        try:
            for seq in range(10):  # a live stream keeps the motors on
                board_peer.write(board_peer.sample(seq))
                time.sleep(0.02)
                motors.read_state()
            assert not watchdog.tripped.is_set()
            # The board goes silent: the watchdog trips within a fraction of the timeout.
            assert watchdog.tripped.wait(1.0)
            assert board.last_sample_age_s() >= hw.stall_timeout_s
            assert [dxl.get(i, ADDR_TORQUE_ENABLE, 1) for i in (1, 2)] == [0, 0]
            with pytest.raises(DeviceError, match="while stopped"):
                motors.write_goal(10, 10)  # the capture loop ends here
        finally:
            watchdog.stop()
            motors.stop()
            board.stop()


def test_smoke_tests_read_the_rig_settings_a_capture_reads(monkeypatch: pytest.MonkeyPatch) -> None:
    from rig.hardware.uvc import UvcCamera
    from tests.helpers.hardware_rig import OVERRIDES_ENV, rig_as_captured

    monkeypatch.setenv(
        OVERRIDES_ENV,
        "rig.hardware.motor_port=/dev/fibercal-dxl rig.hardware.board_port=/dev/fibercal-board "
        "rig.hardware.camera=uvc 'rig.hardware.uvc.device=/dev/v4l/by-id/usb-cam-video-index0'",
    )
    cfg = rig_as_captured()
    assert cfg.hardware is not None
    assert (cfg.hardware.motor_port, cfg.hardware.board_port) == (
        "/dev/fibercal-dxl",
        "/dev/fibercal-board",
    )
    rig = make_hardware_rig(cfg)
    assert isinstance(rig.camera, UvcCamera) and isinstance(rig.motors, DynamixelBus)
    monkeypatch.setenv(OVERRIDES_ENV, "rig.hardware.camera=webcam")
    with pytest.raises(ConfigError, match=r"rig\.hardware\.camera: must be one of"):
        rig_as_captured()
    monkeypatch.delenv(OVERRIDES_ENV)
    assert rig_as_captured().hardware == load_rig_config("hardware").hardware


# -- the real rig (FIBERCAL_HARDWARE=1, make hardware-check): one smoke test per driver, each on
# the settings a capture would use (rig=hardware plus make hardware-check's ARGS) -------------


@pytest.mark.hardware
def test_real_motors_start_read_stop(real_cfg: RigConfig) -> None:
    with DynamixelBus(real_cfg.motor, real_cfg.hardware) as bus:  # type: ignore[arg-type]
        # Hold the rest pose: nothing should move; the pose read back is the rest pose.
        bus.write_goal(0, 0)
        state = bus.read_state()
        assert abs(state.flexor_ticks) <= 5 and abs(state.extensor_ticks) <= 5


@pytest.mark.hardware
def test_real_board_streams_at_rate(real_cfg: RigConfig) -> None:
    board = SerialBoard(real_cfg.board, real_cfg.hardware)  # type: ignore[arg-type]
    board.start()
    try:
        time.sleep(1.0)
        samples = board.read()
        n = len(samples)
        assert 0.8 * real_cfg.board.rate_hz <= n <= 1.2 * real_cfg.board.rate_hz
        assert board.stats["corrupt"] == 0
        # The fibre's light reaches the photodiode, short of the ADC's full scale.
        counts = [s.photodiode_counts for s in samples]
        assert min(counts) > 0 and max(counts) < 2**real_cfg.board.adc_bits - 1
    finally:
        board.stop()


@pytest.mark.hardware
def test_real_stage_answers(real_cfg: RigConfig) -> None:
    stage = make_hardware_rig(real_cfg).stage
    stage.start()
    try:
        stage.read_state()
    finally:
        stage.stop()


@pytest.mark.hardware
def test_real_camera_gives_jpeg_frames(real_cfg: RigConfig) -> None:
    camera = make_camera(real_cfg)  # rig.hardware.camera: kinect, uvc or mkv, as capture
    camera.start()
    try:
        frame = camera.read(timeout_s=2.0)
        assert frame is not None and frame.data[:2] == b"\xff\xd8"
        assert (frame.width, frame.height) == (real_cfg.camera.width, real_cfg.camera.height)
        assert camera.calibration().width == real_cfg.camera.width
    finally:
        camera.stop()
