"""KinectCamera / KinectPlayback against the pyk4a stand-in (pyk4a needs the Azure Kinect SDK)."""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from rig.config import RigConfig
from rig.hardware.kinect import KinectCamera, KinectPlayback, kinect_settings
from rig.interfaces import Camera, DeviceError

STANDIN = Path(__file__).resolve().parents[2] / "helpers" / "pyk4a_standin"
JPEG = b"\xff\xd8\xff\xe0fake-jpeg\xff\xd9"


@pytest.fixture
def pyk4a(monkeypatch: pytest.MonkeyPatch) -> Iterator[ModuleType]:
    monkeypatch.syspath_prepend(str(STANDIN))
    monkeypatch.delitem(sys.modules, "pyk4a", raising=False)
    import pyk4a as module

    assert "STAND-IN FOR TESTS ONLY" in (module.__doc__ or "")
    module.standin_reset()
    yield module
    # Not monkeypatch.delitem: it would record the stand-in and put it back at its undo, where a
    # later test in this process would import it as pyk4a. A real pyk4a removed above is put
    # back by that first delitem's undo.
    sys.modules.pop("pyk4a", None)


def test_missing_pyk4a_names_the_install(
    hw_cfg: RigConfig, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "pyk4a", None)  # import pyk4a -> ImportError
    with pytest.raises(DeviceError, match=r"pip install 'fibercal\[kinect\]' and the Azure Kinect"):
        KinectCamera(hw_cfg.camera).start()


def test_config_mapping(hw_cfg: RigConfig) -> None:
    s = kinect_settings(hw_cfg.camera)
    assert s == {
        "color_resolution": "RES_720P",
        "color_format": "COLOR_MJPG",
        "camera_fps": "FPS_30",
        "encoding": "jpeg",
    }
    cam = dataclasses.replace(hw_cfg.camera, width=3840, height=2160, fps=15.0, color_format="BGRA")
    assert kinect_settings(cam)["color_resolution"] == "RES_2160P"
    assert kinect_settings(cam)["color_format"] == "COLOR_BGRA32"
    with pytest.raises(DeviceError, match=r"rig\.camera\.height"):
        kinect_settings(dataclasses.replace(hw_cfg.camera, height=480))
    with pytest.raises(DeviceError, match=r"rig\.camera\.width"):
        kinect_settings(dataclasses.replace(hw_cfg.camera, width=1920))
    with pytest.raises(DeviceError, match=r"rig\.camera\.color_format"):
        kinect_settings(dataclasses.replace(hw_cfg.camera, color_format="NV12"))


def test_live_frames_timestamps_and_calibration(hw_cfg: RigConfig, pyk4a: ModuleType) -> None:
    camera = KinectCamera(hw_cfg.camera, device_id=0)
    assert isinstance(camera, Camera)
    camera.start()
    try:
        (device,) = pyk4a.standin_devices
        config = device._config
        assert config.color_resolution == pyk4a.ColorResolution.RES_720P
        assert config.color_format == pyk4a.ImageFormat.COLOR_MJPG
        assert config.camera_fps == pyk4a.FPS.FPS_30
        assert config.depth_mode == pyk4a.DepthMode.OFF
        assert config.synchronized_images_only is False

        system_ns = time.monotonic_ns() - 5_000_000
        pyk4a.standin_queue_frame(np.frombuffer(JPEG, np.uint8), 33_366, system_ns)
        pyk4a.standin_queue_frame(None, 66_733, 0)  # a capture without colour
        pyk4a.standin_queue_frame(np.frombuffer(JPEG, np.uint8), 66_733, 0)
        f0 = camera.read(timeout_s=0.5)
        assert f0 is not None
        assert (f0.index, f0.device_time_us, f0.encoding, f0.data) == (0, 33_366, "jpeg", JPEG)
        assert (f0.width, f0.height) == (1280, 720)
        if sys.platform.startswith("linux"):
            assert f0.host_time_ns == system_ns  # the SDK's system stamp, same clock here
        assert camera.read() is None
        t0 = time.monotonic_ns()
        f1 = camera.read()
        assert f1 is not None and f1.index == 1
        assert f1.host_time_ns >= t0  # no system stamp: monotonic at receive
        assert camera.read(timeout_s=0.25) is None  # nothing queued: timeout, not an error
        assert device.get_capture_timeouts[-1] == 250

        calib = camera.calibration()
        assert (calib.width, calib.height) == (1280, 720)
        assert calib.K[0] == 605.1 and calib.K[2] == 639.5 and calib.K[8] == 1.0
        assert len(calib.D) == 8 and calib.distortion_model == "rational_polynomial"
    finally:
        camera.stop()
    assert not device.is_running
    camera.stop()
    with pytest.raises(DeviceError, match="while stopped"):
        camera.read()


def test_missing_device_is_a_device_error(hw_cfg: RigConfig, pyk4a: ModuleType) -> None:
    with pytest.raises(DeviceError, match="Azure Kinect 3: cannot start"):
        KinectCamera(hw_cfg.camera, device_id=3).start()


def test_playback_reads_frames_in_order_then_ends(tmp_path: Path, pyk4a: ModuleType) -> None:
    path = tmp_path / "session.mkv"
    frames = [(JPEG + bytes([i]), 33_333 * i) for i in range(4)]
    frames.insert(2, (None, 50_000))  # depth-only capture in between
    pyk4a.standin_write_recording(path, frames, "COLOR_MJPG", "RES_1080P")
    playback = KinectPlayback(path)
    assert isinstance(playback, Camera)
    playback.start()
    try:
        got = []
        while (frame := playback.read()) is not None:
            got.append(frame)
        assert [f.index for f in got] == [0, 1, 2, 3]
        assert [f.data[-1] for f in got] == [0, 1, 2, 3]
        assert [f.device_time_us for f in got] == [0, 33_333, 66_666, 99_999]
        assert all((f.width, f.height, f.encoding) == (1920, 1080, "jpeg") for f in got)
        assert [f.host_time_ns for f in got] == [f.device_time_us * 1000 for f in got]
        assert playback.read() is None  # stays at the end
        assert playback.calibration().width == 1920
        meta = playback.session_meta()
        assert (meta["read_by"], meta["width"], meta["height"]) == ("pyk4a", 1920, 1080)
        # pyk4a has no call for tags, so PyAV reads them: the stand-in's file is not Matroska.
        assert "not a Matroska file" in meta["tags_unread"]
    finally:
        playback.stop()


def test_playback_missing_file(tmp_path: Path, pyk4a: ModuleType) -> None:
    with pytest.raises(DeviceError, match="no such file"):
        KinectPlayback(tmp_path / "nope.mkv").start()


def test_colour_controls_are_set_from_config_and_read_back(
    hw_cfg: RigConfig, pyk4a: ModuleType
) -> None:
    controls = hw_cfg.camera.controls
    assert controls is not None  # configs/rig/hardware.yaml sets them
    camera = KinectCamera(hw_cfg.camera, device_id=0)
    camera.start()
    try:
        (device,) = pyk4a.standin_devices
        cmd, manual = pyk4a.ColorControlCommand, pyk4a.ColorControlMode.MANUAL
        # Powerline first: the Kinect's exposure steps depend on it.
        assert device.standin_control_log == [
            (cmd.POWERLINE_FREQUENCY, {50: 1, 60: 2}[controls.powerline_hz], manual),
            (cmd.EXPOSURE_TIME_ABSOLUTE, controls.exposure_us, manual),
            (cmd.WHITEBALANCE, controls.white_balance_k, manual),
            (cmd.GAIN, controls.gain, manual),
        ]
        meta = camera.session_meta()
    finally:
        camera.stop()
    assert meta["driver"] == "kinect" and meta["serial"] == "000123456789"
    assert meta["mode"]["color_format"] == "COLOR_MJPG"
    assert meta["controls"] == {
        "exposure_us": controls.exposure_us,
        "exposure_auto": False,
        "white_balance_k": controls.white_balance_k,
        "white_balance_auto": False,
        "gain": controls.gain,
        "powerline_hz": controls.powerline_hz,
    }


def test_no_colour_controls_leave_the_kinect_automatic(
    hw_cfg: RigConfig, pyk4a: ModuleType
) -> None:
    camera = KinectCamera(dataclasses.replace(hw_cfg.camera, controls=None))
    camera.start()
    try:
        (device,) = pyk4a.standin_devices
        assert device.standin_control_log == []
        assert camera.session_meta()["controls"]["exposure_auto"] is True
    finally:
        camera.stop()


def test_colour_controls_outside_the_kinects_ranges_name_the_key(
    hw_cfg: RigConfig, pyk4a: ModuleType, monkeypatch: pytest.MonkeyPatch
) -> None:
    base = hw_cfg.camera.controls
    assert base is not None
    for change, key in (
        ({"white_balance_k": 4505}, "white_balance_k: 4505 K is not a Kinect white balance"),
        ({"white_balance_k": 2000}, "white_balance_k: 2000 K"),
        ({"exposure_us": 200}, "exposure_us: 200 us is outside"),
        ({"gain": 300}, "gain: 300 is outside"),
    ):
        cam = dataclasses.replace(hw_cfg.camera, controls=dataclasses.replace(base, **change))
        with pytest.raises(DeviceError, match=rf"^rig\.camera\.controls\.{key}"):
            KinectCamera(cam)
    # A value the device itself refuses: one line naming the device, control and key; stopped.
    no_gain = dataclasses.replace(base, gain=None)
    camera = KinectCamera(dataclasses.replace(hw_cfg.camera, controls=no_gain))
    narrow = (True, 2500, 4000, 10, 4500, pyk4a.ColorControlMode.AUTO)  # a unit that says so
    monkeypatch.setitem(pyk4a.STANDIN_CAPABILITIES, pyk4a.ColorControlCommand.WHITEBALANCE, narrow)
    with pytest.raises(
        DeviceError, match=r"^Azure Kinect 0: refuses whitebalance = 4500 \(rig\.ca"
    ):
        camera.start()
    assert not pyk4a.standin_devices[-1].is_running
