"""An Orbbec Femto Bolt or Mega through Orbbec's own binding, ``pyorbbecsdk`` (Orbbec SDK v2),
as ``rig.hardware.camera: orbbec``.

**Untested on hardware**: the binding imports and enumerates devices without one (tested), no
frame has come through yet. The binding is imported in :meth:`OrbbecCamera.start`. Bring-up:
docs/hardware.md, "Orbbec Femto Bolt or Mega"; the SDK calls it uses: "Driver notes" there.
"""

from __future__ import annotations

import time
from typing import Any

from rig.config import CameraConfig, ColorControls
from rig.interfaces import CameraCalibration, ColorFrame, DeviceError

INSTALL_HINT = (
    "pip install --no-deps 'pyorbbecsdk2>=2.1' (its declared numpy<2, av and open3d pins are "
    "not needed for colour frames)"
)
#: ``OBPowerLineFreqMode``: 1 is 50 Hz, 2 is 60 Hz.
POWERLINE_VALUES = {50: 1, 60: 2}
#: Exposure in the colour sensor's units, taken as UVC's 100 us (assumed: the Femto's colour
#: camera is a UVC device; the device's range is recorded beside the value read back).
EXPOSURE_UNIT_US = 100


def _import_pyorbbecsdk() -> Any:
    try:
        import pyorbbecsdk
    except ImportError as exc:
        raise DeviceError(f"Orbbec support is not installed: {INSTALL_HINT}") from exc
    return pyorbbecsdk


class OrbbecCamera:
    """:class:`rig.interfaces.Camera` on an Orbbec Femto's colour stream (MJPG), untested on
    hardware.

    Parameters
    ----------
    camera
        Size, rate and colour controls (``rig.camera``).
    device_index
        The device's index in the SDK's list (``rig.hardware.kinect_device_id``).
    """

    def __init__(self, camera: CameraConfig, device_index: int = 0) -> None:
        if camera.color_format.upper() != "MJPG":
            raise DeviceError(
                f"rig.camera.color_format: {camera.color_format!r}; the Orbbec driver records MJPG"
            )
        self._camera = camera
        self._index = device_index
        self._name = f"Orbbec camera {device_index}"
        self._sdk: Any = None
        self._pipeline: Any = None
        self._frames = 0
        self._calibration: CameraCalibration | None = None
        self._meta: dict[str, Any] = {}

    def start(self) -> None:
        if self._pipeline is not None:
            return
        ob = self._sdk = _import_pyorbbecsdk()
        cam = self._camera
        try:
            # The SDK logs to ./Log in the working directory by default: errors to the console only.
            ob.Context.set_logger_to_file(ob.OBLogLevel.NONE, "")
            ob.Context.set_logger_to_console(ob.OBLogLevel.ERROR)
            devices = ob.Context().query_devices()
            count = int(devices.get_count())
            if self._index >= count:
                raise DeviceError(
                    f"{self._name}: no such device ({count} Orbbec device(s) connected)"
                )
            device = devices.get_device_by_index(self._index)
            pipeline = ob.Pipeline(device)
            profiles = pipeline.get_stream_profile_list(ob.OBSensorType.COLOR_SENSOR)
            try:
                profile = profiles.get_video_stream_profile(
                    cam.width, cam.height, ob.OBFormat.MJPG, int(cam.fps)
                )
            except ob.OBError as exc:
                raise DeviceError(
                    f"{self._name}: gives no MJPG {cam.width}x{cam.height} at {cam.fps:g} fps "
                    f"({exc})"
                ) from exc
            config = ob.Config()
            config.enable_stream(profile)
            controls = self._set_controls(ob, device, cam.controls)
            pipeline.start(config)
            info = device.get_device_info()
            self._calibration = self._intrinsics(pipeline.get_camera_param())
        except ob.OBError as exc:
            raise DeviceError(f"{self._name}: {exc}") from exc
        self._meta = {
            "driver": "orbbec",
            "device_index": self._index,
            "serial": str(info.get_serial_number()),
            "firmware": str(info.get_firmware_version()),
            "controls": controls,
        }
        self._pipeline = pipeline

    def _set_controls(self, ob: Any, device: Any, controls: ColorControls | None) -> dict[str, Any]:
        """Manual exposure and white balance, gain and powerline; each read back."""
        if controls is None:
            return {"exposure": "auto", "white_balance": "auto"}
        prop = ob.OBPropertyID
        got: dict[str, Any] = {}
        if controls.powerline_hz is not None:
            mode = POWERLINE_VALUES[controls.powerline_hz]
            device.set_int_property(prop.OB_PROP_COLOR_POWER_LINE_FREQUENCY_INT, mode)
        if controls.exposure_us is not None:
            device.set_bool_property(prop.OB_PROP_COLOR_AUTO_EXPOSURE_BOOL, False)
            value = round(controls.exposure_us / EXPOSURE_UNIT_US)
            self._check_range(device, prop.OB_PROP_COLOR_EXPOSURE_INT, value, "exposure_us")
            device.set_int_property(prop.OB_PROP_COLOR_EXPOSURE_INT, value)
            got["exposure_device_units"] = int(
                device.get_int_property(prop.OB_PROP_COLOR_EXPOSURE_INT)
            )
        if controls.white_balance_k is not None:
            device.set_bool_property(prop.OB_PROP_COLOR_AUTO_WHITE_BALANCE_BOOL, False)
            wb = controls.white_balance_k
            self._check_range(device, prop.OB_PROP_COLOR_WHITE_BALANCE_INT, wb, "white_balance_k")
            device.set_int_property(prop.OB_PROP_COLOR_WHITE_BALANCE_INT, wb)
            got["white_balance_k"] = int(
                device.get_int_property(prop.OB_PROP_COLOR_WHITE_BALANCE_INT)
            )
        if controls.gain is not None:
            self._check_range(device, prop.OB_PROP_COLOR_GAIN_INT, controls.gain, "gain")
            device.set_int_property(prop.OB_PROP_COLOR_GAIN_INT, controls.gain)
            got["gain"] = int(device.get_int_property(prop.OB_PROP_COLOR_GAIN_INT))
        return got

    def _check_range(self, device: Any, prop: Any, value: int, key: str) -> None:
        r = device.get_int_property_range(prop)
        if not int(r.min) <= value <= int(r.max):
            raise DeviceError(
                f"{self._name}: rig.camera.controls.{key} gives {value}, outside the device's "
                f"{int(r.min)}-{int(r.max)}"
            )

    def _intrinsics(self, param: Any) -> CameraCalibration:
        k, d = param.rgb_intrinsic, param.rgb_distortion
        if (int(k.width), int(k.height)) != (self._camera.width, self._camera.height):
            raise DeviceError(
                f"{self._name}: colour intrinsics for {int(k.width)}x{int(k.height)}, the stream "
                f"is {self._camera.width}x{self._camera.height}"
            )
        # OpenCV's rational order: k1 k2 p1 p2 k3 k4 k5 k6.
        coeffs = (d.k1, d.k2, d.p1, d.p2, d.k3, d.k4, d.k5, d.k6)
        return CameraCalibration(
            width=self._camera.width,
            height=self._camera.height,
            K=(float(k.fx), 0.0, float(k.cx), 0.0, float(k.fy), float(k.cy), 0.0, 0.0, 1.0),
            D=tuple(float(c) for c in coeffs),
            distortion_model="rational_polynomial",
        )

    def read(self, timeout_s: float = 1.0) -> ColorFrame | None:
        """Next colour frame, or ``None`` if none arrived within ``timeout_s``."""
        if self._pipeline is None:
            raise DeviceError(f"{self._name}: read while stopped")
        ob = self._sdk
        try:
            frames = self._pipeline.wait_for_frames(max(0, int(timeout_s * 1000)))
            color = frames.get_color_frame() if frames is not None else None
        except ob.OBError as exc:
            raise DeviceError(f"{self._name}: capture failed: {exc}") from exc
        if color is None:
            return None
        received_ns = time.monotonic_ns()
        if color.get_format() != ob.OBFormat.MJPG:
            raise DeviceError(f"{self._name}: frame in {color.get_format()}, not MJPG")
        data = bytes(color.get_data())
        frame = ColorFrame(
            index=self._frames,
            device_time_us=int(color.get_timestamp_us()),
            host_time_ns=received_ns,
            encoding="jpeg",
            data=data,
            width=self._camera.width,
            height=self._camera.height,
        )
        self._frames += 1
        return frame

    def calibration(self) -> CameraCalibration:
        if self._pipeline is None or self._calibration is None:
            raise DeviceError(f"{self._name}: calibration while stopped")
        return self._calibration

    def session_meta(self) -> dict[str, Any]:
        """Serial, firmware and the colour controls as read back."""
        return dict(self._meta)

    def stop(self) -> None:
        pipeline, self._pipeline = self._pipeline, None
        if pipeline is not None:
            pipeline.stop()
