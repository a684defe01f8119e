"""OrbbecCamera, untested on hardware: what runs without a device, against Orbbec's real binding
(pyorbbecsdk2, installed with ``pip install --no-deps``; skipped where it is not installed)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest

from rig.config import RigConfig
from rig.hardware import make_hardware_rig
from rig.hardware.orbbec import POWERLINE_VALUES, OrbbecCamera
from rig.interfaces import Camera, DeviceError


def test_missing_binding_names_the_install(
    hw_cfg: RigConfig, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "pyorbbecsdk", None)  # import pyorbbecsdk -> ImportError
    with pytest.raises(
        DeviceError, match=r"Orbbec support is not installed: pip install --no-deps"
    ):
        OrbbecCamera(hw_cfg.camera).start()


def test_the_rig_takes_it_from_config_and_refuses_bgra(hw_cfg: RigConfig) -> None:
    assert hw_cfg.hardware is not None
    hw = dataclasses.replace(hw_cfg.hardware, camera="orbbec")
    camera = make_hardware_rig(dataclasses.replace(hw_cfg, hardware=hw)).camera
    assert isinstance(camera, OrbbecCamera) and isinstance(camera, Camera)
    with pytest.raises(DeviceError, match=r"rig\.camera\.color_format: 'BGRA'; the Orbbec driver"):
        OrbbecCamera(dataclasses.replace(hw_cfg.camera, color_format="BGRA"))


def test_without_a_device_start_is_one_line_and_writes_no_log(
    hw_cfg: RigConfig, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("pyorbbecsdk")
    monkeypatch.chdir(tmp_path)  # the SDK's default log folder is ./Log
    camera = OrbbecCamera(hw_cfg.camera, device_index=0)
    with pytest.raises(DeviceError) as err:
        camera.start()
    assert str(err.value) == "Orbbec camera 0: no such device (0 Orbbec device(s) connected)"
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(DeviceError, match="read while stopped"):
        camera.read()


def test_the_driver_uses_names_the_binding_has() -> None:
    ob = pytest.importorskip("pyorbbecsdk")
    assert issubclass(ob.OBError, Exception)
    assert int(ob.OBFormat.MJPG) >= 0 and ob.OBSensorType.COLOR_SENSOR is not None
    modes = ob.OBPowerLineFreqMode
    assert {50: modes.FREQUENCY_50HZ.value, 60: modes.FREQUENCY_60HZ.value} == POWERLINE_VALUES
    for name in (
        "OB_PROP_COLOR_AUTO_EXPOSURE_BOOL",
        "OB_PROP_COLOR_EXPOSURE_INT",
        "OB_PROP_COLOR_AUTO_WHITE_BALANCE_BOOL",
        "OB_PROP_COLOR_WHITE_BALANCE_INT",
        "OB_PROP_COLOR_GAIN_INT",
        "OB_PROP_COLOR_POWER_LINE_FREQUENCY_INT",
    ):
        assert hasattr(ob.OBPropertyID, name), name
    for cls, methods in (
        (
            ob.Pipeline,
            ("get_stream_profile_list", "start", "stop", "wait_for_frames", "get_camera_param"),
        ),
        (ob.Config, ("enable_stream",)),
        (ob.StreamProfileList, ("get_video_stream_profile",)),
        (ob.FrameSet, ("get_color_frame",)),
        (ob.ColorFrame, ("get_data", "get_timestamp_us", "get_format")),
        (
            ob.Device,
            (
                "set_int_property",
                "set_bool_property",
                "get_int_property",
                "get_int_property_range",
                "get_device_info",
            ),
        ),
        (ob.DeviceInfo, ("get_serial_number", "get_firmware_version")),
        (ob.Context, ("query_devices", "set_logger_to_file", "set_logger_to_console")),
        (ob.OBCameraParam, ("rgb_intrinsic", "rgb_distortion")),
    ):
        missing = [m for m in methods if not hasattr(cls, m)]
        assert not missing, (cls.__name__, missing)
