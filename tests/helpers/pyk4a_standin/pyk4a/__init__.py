"""STAND-IN FOR TESTS ONLY — this is not pyk4a.

It mimics exactly the subset of pyk4a 1.5's API (etiennedub/pyk4a) that
``rig/hardware/kinect.py`` uses (names, enum values, attributes, signatures), so the driver runs
where the Azure Kinect SDK cannot be installed; tests put its folder on ``sys.path``. Colour
controls fail outside the capabilities pyk4a's own test device reports, as the SDK does. What
the real library gets from a device or an ``.mkv`` comes from the test: ``standin_queue_frame``
feeds live captures, and a "recording" is a JSON file written by ``standin_write_recording``.
"""

from __future__ import annotations

import json
from collections import deque
from enum import IntEnum
from pathlib import Path
from typing import Any

import numpy as np


# -- config.py ---------------------------------------------------------------------------
class FPS(IntEnum):
    FPS_5 = 0
    FPS_15 = 1
    FPS_30 = 2


class ImageFormat(IntEnum):
    COLOR_MJPG = 0
    COLOR_NV12 = 1
    COLOR_YUY2 = 2
    COLOR_BGRA32 = 3
    DEPTH16 = 4
    IR16 = 5
    CUSTOM8 = 6
    CUSTOM16 = 7
    CUSTOM = 8


class DepthMode(IntEnum):
    OFF = 0
    NFOV_2X2BINNED = 1
    NFOV_UNBINNED = 2
    WFOV_2X2BINNED = 3
    WFOV_UNBINNED = 4
    PASSIVE_IR = 5


class ColorResolution(IntEnum):
    OFF = 0
    RES_720P = 1
    RES_1080P = 2
    RES_1440P = 3
    RES_1536P = 4
    RES_2160P = 5
    RES_3072P = 6


class ColorControlCommand(IntEnum):
    EXPOSURE_TIME_ABSOLUTE = 0
    AUTO_EXPOSURE_PRIORITY = 1  # deprecated
    BRIGHTNESS = 2
    CONTRAST = 3
    SATURATION = 4
    SHARPNESS = 5
    WHITEBALANCE = 6
    BACKLIGHT_COMPENSATION = 7
    GAIN = 8
    POWERLINE_FREQUENCY = 9


class ColorControlMode(IntEnum):
    AUTO = 0
    MANUAL = 1


#: (supports auto, min, max, step, default value, default mode) per command, as pyk4a's test
#: device reports them (etiennedub/pyk4a ``tests/plugins/device.py``).
STANDIN_CAPABILITIES = {
    ColorControlCommand.EXPOSURE_TIME_ABSOLUTE: (
        True,
        500,
        133330,
        100,
        16670,
        ColorControlMode.AUTO,
    ),
    ColorControlCommand.WHITEBALANCE: (True, 2500, 12500, 10, 4500, ColorControlMode.AUTO),
    ColorControlCommand.GAIN: (False, 0, 255, 1, 128, ColorControlMode.MANUAL),
    ColorControlCommand.POWERLINE_FREQUENCY: (False, 1, 2, 1, 2, ColorControlMode.MANUAL),
    ColorControlCommand.BRIGHTNESS: (False, 0, 255, 1, 128, ColorControlMode.MANUAL),
}


class Config:
    def __init__(
        self,
        color_resolution: ColorResolution = ColorResolution.RES_720P,
        color_format: ImageFormat = ImageFormat.COLOR_BGRA32,
        depth_mode: DepthMode = DepthMode.NFOV_UNBINNED,
        camera_fps: FPS = FPS.FPS_30,
        synchronized_images_only: bool = True,
        depth_delay_off_color_usec: int = 0,
        wired_sync_mode: int = 0,
        subordinate_delay_off_master_usec: int = 0,
        disable_streaming_indicator: bool = False,
    ) -> None:
        self.color_resolution = color_resolution
        self.color_format = color_format
        self.depth_mode = depth_mode
        self.camera_fps = camera_fps
        self.synchronized_images_only = synchronized_images_only


# -- errors.py ---------------------------------------------------------------------------
class K4AException(Exception):
    pass


class K4ATimeoutException(K4AException):
    pass


# -- calibration.py ----------------------------------------------------------------------
class CalibrationType(IntEnum):
    UNKNOWN = -1
    DEPTH = 0
    COLOR = 1
    GYRO = 2
    ACCEL = 3
    NUM = 4


class Calibration:
    def __init__(self, camera_matrix: Any, distortion: Any) -> None:
        self._k = np.asarray(camera_matrix, dtype=np.float64)
        self._d = np.asarray(distortion, dtype=np.float64)

    def get_camera_matrix(self, camera: CalibrationType) -> np.ndarray:
        if camera not in (CalibrationType.COLOR, CalibrationType.DEPTH):
            raise ValueError("Camera matrix only available for color and depth cameras.")
        return self._k.copy()

    def get_distortion_coefficients(self, camera: CalibrationType) -> np.ndarray:
        if camera not in (CalibrationType.COLOR, CalibrationType.DEPTH):
            raise ValueError("Distortion coefficients only available for color and depth cameras.")
        return self._d.copy()


#: What a device reports by default (8 OpenCV rational coefficients, as pyk4a returns).
STANDIN_CALIBRATION = Calibration(
    [[605.1, 0.0, 639.5], [0.0, 604.9, 366.2], [0.0, 0.0, 1.0]],
    [0.51, -2.7, 0.0007, -0.0003, 1.5, 0.39, -2.5, 1.4],
)


# -- capture.py --------------------------------------------------------------------------
class PyK4ACapture:
    def __init__(self, color: np.ndarray | None, timestamp_usec: int, system_nsec: int) -> None:
        self._color = color
        self._color_timestamp_usec = timestamp_usec
        self._color_system_timestamp_nsec = system_nsec

    @property
    def color(self) -> np.ndarray | None:
        return self._color

    @property
    def color_timestamp_usec(self) -> int:
        return self._color_timestamp_usec

    @property
    def color_system_timestamp_nsec(self) -> int:
        return self._color_system_timestamp_nsec


# -- pyk4a.py ----------------------------------------------------------------------------
_LIVE: deque[PyK4ACapture] = deque()
#: Every PyK4A created, so tests can check the Config the driver built.
standin_devices: list[PyK4A] = []


def standin_queue_frame(color: np.ndarray | None, timestamp_usec: int, system_nsec: int) -> None:
    """Test hook (not pyk4a): the next capture a live device returns."""
    _LIVE.append(PyK4ACapture(color, timestamp_usec, system_nsec))


def standin_reset() -> None:
    _LIVE.clear()
    standin_devices.clear()


class PyK4A:
    TIMEOUT_WAIT_INFINITE = -1

    def __init__(self, config: Config | None = None, device_id: int = 0, thread_safe: bool = True):
        self._config = config if config is not None else Config()
        self._device_id = device_id
        self.is_running = False
        self.get_capture_timeouts: list[int] = []
        #: command -> (value, mode), the device's defaults at power-up.
        self.standin_controls = {cmd: (cap[4], cap[5]) for cmd, cap in STANDIN_CAPABILITIES.items()}
        #: Every ``_set_color_control`` call, in order: (command, value, mode).
        self.standin_control_log: list[tuple[ColorControlCommand, int, ColorControlMode]] = []
        standin_devices.append(self)

    def start(self) -> None:
        if self._device_id != 0:
            raise K4AException(f"no device {self._device_id}")
        self.is_running = True

    def stop(self) -> None:
        self.is_running = False

    def get_capture(self, timeout: int = TIMEOUT_WAIT_INFINITE) -> PyK4ACapture:
        if not self.is_running:
            raise K4AException("Device is not opened")
        self.get_capture_timeouts.append(timeout)
        if not _LIVE:
            raise K4ATimeoutException()
        return _LIVE.popleft()

    @property
    def calibration(self) -> Calibration:
        return STANDIN_CALIBRATION

    @property
    def serial(self) -> str:
        self._validate_is_opened()
        return "000123456789"

    def _validate_is_opened(self) -> None:
        if not self.is_running:
            raise K4AException("Device is not opened")

    def _get_color_control(self, cmd: ColorControlCommand) -> tuple[int, ColorControlMode]:
        self._validate_is_opened()
        value, mode = self.standin_controls[ColorControlCommand(cmd)]
        return value, ColorControlMode(mode)

    def _set_color_control(
        self, cmd: ColorControlCommand, value: int, mode: ColorControlMode = ColorControlMode.MANUAL
    ) -> None:
        self._validate_is_opened()
        command = ColorControlCommand(cmd)
        supports_auto, lo, hi, _step, default, _ = STANDIN_CAPABILITIES[command]
        self.standin_control_log.append((command, value, ColorControlMode(mode)))
        if mode == ColorControlMode.AUTO:
            if not supports_auto:
                raise K4AException()
            self.standin_controls[command] = (default, ColorControlMode.AUTO)
            return
        if not lo <= value <= hi:
            raise K4AException()
        self.standin_controls[command] = (value, ColorControlMode.MANUAL)

    @property
    def exposure(self) -> int:
        return self._get_color_control(ColorControlCommand.EXPOSURE_TIME_ABSOLUTE)[0]

    @exposure.setter
    def exposure(self, value: int) -> None:
        self._set_color_control(ColorControlCommand.EXPOSURE_TIME_ABSOLUTE, value)

    @property
    def exposure_mode_auto(self) -> bool:
        mode = self._get_color_control(ColorControlCommand.EXPOSURE_TIME_ABSOLUTE)[1]
        return mode == ColorControlMode.AUTO

    @exposure_mode_auto.setter
    def exposure_mode_auto(self, mode_auto: bool, value: int = 2500) -> None:
        mode = ColorControlMode.AUTO if mode_auto else ColorControlMode.MANUAL
        self._set_color_control(ColorControlCommand.EXPOSURE_TIME_ABSOLUTE, value=value, mode=mode)

    @property
    def whitebalance(self) -> int:
        return self._get_color_control(ColorControlCommand.WHITEBALANCE)[0]

    @whitebalance.setter
    def whitebalance(self, value: int) -> None:
        self._set_color_control(ColorControlCommand.WHITEBALANCE, value)

    @property
    def whitebalance_mode_auto(self) -> bool:
        return self._get_color_control(ColorControlCommand.WHITEBALANCE)[1] == ColorControlMode.AUTO

    @whitebalance_mode_auto.setter
    def whitebalance_mode_auto(self, mode_auto: bool, value: int = 2500) -> None:
        mode = ColorControlMode.AUTO if mode_auto else ColorControlMode.MANUAL
        self._set_color_control(ColorControlCommand.WHITEBALANCE, value=value, mode=mode)

    @property
    def gain(self) -> int:
        return self._get_color_control(ColorControlCommand.GAIN)[0]

    @gain.setter
    def gain(self, value: int) -> None:
        self._set_color_control(ColorControlCommand.GAIN, value)

    @property
    def powerline_frequency(self) -> int:
        return self._get_color_control(ColorControlCommand.POWERLINE_FREQUENCY)[0]

    @powerline_frequency.setter
    def powerline_frequency(self, value: int) -> None:
        self._set_color_control(ColorControlCommand.POWERLINE_FREQUENCY, value)


# -- playback.py -------------------------------------------------------------------------
def standin_write_recording(
    path: Path, frames: list[tuple[bytes | None, int]], color_format: str, resolution: str
) -> None:
    """Test hook (not pyk4a): a "recording" of ``(colour bytes or None, device usec)``."""
    records = [{"color": None if c is None else c.hex(), "usec": t} for c, t in frames]
    doc = {"color_format": color_format, "color_resolution": resolution, "frames": records}
    Path(path).write_text(json.dumps(doc))


class PyK4APlayback:
    def __init__(self, path: str | Path, thread_safe: bool = True) -> None:
        self._path = Path(path)
        self._handle: dict[str, Any] | None = None
        self._next = 0

    def open(self) -> None:
        if self._handle:
            raise K4AException("Playback already opened")
        try:
            self._handle = json.loads(self._path.read_text())
        except (OSError, ValueError) as exc:
            raise K4AException(f"Cannot open file {self._path}") from exc

    def close(self) -> None:
        if not self._handle:
            raise K4AException("Playback not opened.")
        self._handle = None

    @property
    def configuration(self) -> dict[str, Any]:
        if not self._handle:
            raise K4AException("Playback not opened.")
        return {
            "color_format": ImageFormat[self._handle["color_format"]],
            "color_resolution": ColorResolution[self._handle["color_resolution"]],
            "depth_mode": DepthMode.OFF,
            "camera_fps": FPS.FPS_30,
        }

    @property
    def calibration(self) -> Calibration:
        if not self._handle:
            raise K4AException("Playback not opened.")
        return STANDIN_CALIBRATION

    def get_next_capture(self) -> PyK4ACapture:
        if not self._handle:
            raise K4AException("Playback not opened.")
        frames = self._handle["frames"]
        if self._next >= len(frames):
            raise EOFError()
        rec = frames[self._next]
        self._next += 1
        color = (
            None if rec["color"] is None else np.frombuffer(bytes.fromhex(rec["color"]), np.uint8)
        )
        return PyK4ACapture(color, rec["usec"], 0)
