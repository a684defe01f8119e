"""Azure Kinect colour stream, live through ``pyk4a``, and ``.mkv`` playback (pyk4a or PyAV).

Colour only (the depth engine never starts); MJPG frames kept as the camera's JPEG bytes, BGRA as
raw bytes. ``pyk4a`` is imported in ``start()``. Bring-up: docs/hardware.md, "Azure Kinect: SDK
and pyk4a"; the pyk4a API it was written against: docs/hardware.md, "Driver notes".
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rig.config import CameraConfig, ColorControls
from rig.interfaces import CameraCalibration, Clock, ColorFrame, DeviceError

INSTALL_HINT = "pip install 'fibercal[kinect]' and the Azure Kinect SDK (libk4a)"

#: Colour height -> (pyk4a ``ColorResolution`` member, width); 16:9 modes only.
RESOLUTIONS = {720: ("RES_720P", 1280), 1080: ("RES_1080P", 1920), 1440: ("RES_1440P", 2560)}
RESOLUTIONS[2160] = ("RES_2160P", 3840)
#: ``camera.color_format`` -> (pyk4a ``ImageFormat`` member, :class:`ColorFrame` encoding).
FORMATS = {"MJPG": ("COLOR_MJPG", "jpeg"), "BGRA": ("COLOR_BGRA32", "bgra")}
#: ``camera.fps`` -> pyk4a ``FPS`` member.
RATES = {5: "FPS_5", 15: "FPS_15", 30: "FPS_30"}


def _pyk4a_importable() -> bool:
    try:
        _import_pyk4a()
    except DeviceError:
        return False
    return True


def _import_pyk4a() -> Any:
    try:
        import pyk4a
    except ImportError as exc:
        raise DeviceError(f"Azure Kinect support is not installed: {INSTALL_HINT}") from exc
    return pyk4a


def kinect_settings(camera: CameraConfig) -> dict[str, str]:
    """Names of the pyk4a enum members for a camera config, checked; plus the frame encoding.

    Every 16:9 mode the Kinect offers (720p-2160p) runs at 5, 15 and 30 fps.

    Raises
    ------
    DeviceError
        Naming the config key (``rig.camera.height`` ...) that has no Kinect mode.
    """
    if camera.height not in RESOLUTIONS:
        raise DeviceError(f"rig.camera.height: {camera.height} is not one of {sorted(RESOLUTIONS)}")
    resolution, width = RESOLUTIONS[camera.height]
    if camera.width != width:
        raise DeviceError(f"rig.camera.width: {camera.width} != {width} for {camera.height}p")
    fmt = camera.color_format.upper()
    if fmt not in FORMATS:
        raise DeviceError(
            f"rig.camera.color_format: {camera.color_format!r} not in {list(FORMATS)}"
        )
    if camera.fps not in RATES:
        raise DeviceError(f"rig.camera.fps: {camera.fps} is not one of {sorted(RATES)}")
    return {
        "color_resolution": resolution,
        "color_format": FORMATS[fmt][0],
        "camera_fps": RATES[int(camera.fps)],
        "encoding": FORMATS[fmt][1],
    }


def _same_clock_as_monotonic() -> bool:
    # pyk4a's system timestamps follow time.perf_counter_ns(); on Linux that is CLOCK_MONOTONIC,
    # the host clock of every other sample. Elsewhere the clocks may differ: use receive time.
    info = time.get_clock_info
    return info("perf_counter").implementation == info("monotonic").implementation


def _frame(capture: Any, index: int, encoding: str, width: int, height: int, host_ns: int) -> Any:
    color = capture.color
    if color is None:
        return None
    return ColorFrame(
        index=index,
        device_time_us=int(capture.color_timestamp_usec),
        host_time_ns=host_ns,
        encoding=encoding,
        data=color.tobytes(),  # MJPG: the encoded JPEG buffer itself; BGRA: raw pixels
        width=width,
        height=height,
    )


def _calibration(calib: Any, pyk4a: Any, width: int, height: int) -> CameraCalibration:
    k = calib.get_camera_matrix(pyk4a.CalibrationType.COLOR)
    d = calib.get_distortion_coefficients(pyk4a.CalibrationType.COLOR)
    # pyk4a gives OpenCV's 8 rational coefficients (k1, k2, p1, p2, k3, k4, k5, k6).
    return CameraCalibration(
        width=width,
        height=height,
        K=tuple(float(v) for v in k.reshape(-1)),
        D=tuple(float(v) for v in d.reshape(-1)),
        distortion_model="rational_polynomial" if len(d.reshape(-1)) == 8 else "plumb_bob",
    )


#: Kinect ``powerline_frequency`` values (k4a_color_control_command_t): 1 is 50 Hz, 2 is 60 Hz.
POWERLINE_VALUES = {50: 1, 60: 2}


def _set_color_controls(device: Any, controls: ColorControls, name: str, k4a_error: Any) -> None:
    """Powerline first (the exposure steps follow it), then manual exposure, white balance and
    gain, each through pyk4a's properties (their setters switch a control to manual)."""
    wanted: list[tuple[str, str, int]] = []
    if controls.powerline_hz is not None:
        wanted.append(
            ("powerline_frequency", "powerline_hz", POWERLINE_VALUES[controls.powerline_hz])
        )
    if controls.exposure_us is not None:
        wanted.append(("exposure", "exposure_us", controls.exposure_us))
    if controls.white_balance_k is not None:
        wanted.append(("whitebalance", "white_balance_k", controls.white_balance_k))
    if controls.gain is not None:
        wanted.append(("gain", "gain", controls.gain))
    for prop, key, value in wanted:
        try:
            setattr(device, prop, value)
        except k4a_error as exc:
            raise DeviceError(
                f"{name}: refuses {prop} = {value} (rig.camera.controls.{key}): {exc!r}"
            ) from exc


def _read_color_controls(device: Any) -> dict[str, Any]:
    """The colour controls as the device reports them after they were set."""
    return {
        "exposure_us": int(device.exposure),
        "exposure_auto": bool(device.exposure_mode_auto),
        "white_balance_k": int(device.whitebalance),
        "white_balance_auto": bool(device.whitebalance_mode_auto),
        "gain": int(device.gain),
        "powerline_hz": {v: k for k, v in POWERLINE_VALUES.items()}.get(
            int(device.powerline_frequency)
        ),
    }


def check_kinect_controls(controls: ColorControls | None) -> None:
    """The colour controls against the Kinect's ranges (its color-control capabilities).

    Raises
    ------
    DeviceError
        Naming the ``rig.camera.controls`` key out of range.
    """
    if controls is None:
        return
    wb = controls.white_balance_k
    if wb is not None and not (2500 <= wb <= 12500 and wb % 10 == 0):
        raise DeviceError(
            f"rig.camera.controls.white_balance_k: {wb} K is not a Kinect white balance "
            "(2500-12500 K in steps of 10)"
        )
    if controls.exposure_us is not None and not 500 <= controls.exposure_us <= 133330:
        raise DeviceError(
            f"rig.camera.controls.exposure_us: {controls.exposure_us} us is outside the "
            "Kinect's 500-133330 us"
        )
    if controls.gain is not None and not 0 <= controls.gain <= 255:
        raise DeviceError(
            f"rig.camera.controls.gain: {controls.gain} is outside the Kinect's 0-255"
        )


class KinectCamera:
    """:class:`rig.interfaces.Camera` on a live Azure Kinect (colour stream only).

    Parameters
    ----------
    camera
        Resolution, fps and colour format (``MJPG`` or ``BGRA``).
    device_id
        Kinect index (``hardware.kinect_device_id``).
    """

    def __init__(self, camera: CameraConfig, device_id: int = 0) -> None:
        self._camera = camera
        self._device_id = device_id
        self._settings = kinect_settings(camera)
        check_kinect_controls(camera.controls)
        self._device: Any = None
        self._meta: dict[str, Any] = {}
        self._pyk4a: Any = None
        self._index = 0
        self._system_clock_ok = _same_clock_as_monotonic()

    def start(self) -> None:
        if self._device is not None:
            return
        pyk4a = self._pyk4a = _import_pyk4a()
        s = self._settings
        config = pyk4a.Config(
            color_resolution=getattr(pyk4a.ColorResolution, s["color_resolution"]),
            color_format=getattr(pyk4a.ImageFormat, s["color_format"]),
            depth_mode=pyk4a.DepthMode.OFF,
            camera_fps=getattr(pyk4a.FPS, s["camera_fps"]),
            synchronized_images_only=False,
        )
        device = pyk4a.PyK4A(config=config, device_id=self._device_id)
        name = f"Azure Kinect {self._device_id}"
        try:
            device.start()
        except pyk4a.K4AException as exc:
            raise DeviceError(f"{name}: cannot start: {exc!r}") from exc
        try:
            if self._camera.controls is not None:
                _set_color_controls(device, self._camera.controls, name, pyk4a.K4AException)
            self._meta = {
                "driver": "kinect",
                "device_id": self._device_id,
                "serial": str(device.serial),
                "mode": {k: v for k, v in s.items() if k != "encoding"},
                "controls": _read_color_controls(device),
            }
        except BaseException:
            device.stop()
            raise
        self._device = device

    def read(self, timeout_s: float = 1.0) -> ColorFrame | None:
        """Next colour frame, or ``None`` if none arrived within ``timeout_s``."""
        if self._device is None:
            raise DeviceError(f"Azure Kinect {self._device_id}: read while stopped")
        pyk4a = self._pyk4a
        try:
            capture = self._device.get_capture(timeout=max(0, int(timeout_s * 1000)))
        except pyk4a.K4ATimeoutException:
            return None
        except pyk4a.K4AException as exc:
            raise DeviceError(f"Azure Kinect {self._device_id}: capture failed: {exc!r}") from exc
        received_ns = time.monotonic_ns()
        system_ns = (
            int(capture.color_system_timestamp_nsec or 0) if capture.color is not None else 0
        )
        host_ns = system_ns if (system_ns > 0 and self._system_clock_ok) else received_ns
        frame = _frame(
            capture,
            self._index,
            self._settings["encoding"],
            self._camera.width,
            self._camera.height,
            host_ns,
        )
        if frame is not None:
            self._index += 1
        return frame

    def calibration(self) -> CameraCalibration:
        if self._device is None:
            raise DeviceError(f"Azure Kinect {self._device_id}: calibration while stopped")
        return _calibration(
            self._device.calibration, self._pyk4a, self._camera.width, self._camera.height
        )

    def session_meta(self) -> dict[str, Any]:
        """Serial, colour mode and the colour controls as the device reports them."""
        return dict(self._meta)

    def stop(self) -> None:
        device, self._device = self._device, None
        if device is not None and device.is_running:
            device.stop()


class KinectPlayback:
    """:class:`rig.interfaces.Camera` replaying the colour track of a Kinect ``.mkv`` recording.

    Read through pyk4a (the SDK's playback) where it imports, else through PyAV
    (:mod:`rig.hardware.k4a_mkv`), with the same frames, device timestamps and intrinsics;
    ``backend`` picks one (``"auto"``, ``"pyk4a"``, ``"pyav"``).

    Without a ``clock`` frames come in file order as fast as they are read, :meth:`read`
    returning ``None`` at the end (and after it); a frame's host time is its recorded system
    timestamp when there is one, else its device timestamp in ns (the recording's own
    timeline). With a ``clock`` (the camera of a capture, ``rig.hardware.camera=mkv``) it plays
    in real time on that clock: the first frame at :meth:`start`, each later one as far after
    it as the device clock says, stamped with that host time; the end of the recording is then
    a camera that stopped (:class:`DeviceError`), as a live one that stops sending would be.
    """

    def __init__(self, path: str | Path, clock: Clock | None = None, backend: str = "auto") -> None:
        if backend not in ("auto", "pyk4a", "pyav"):
            raise ValueError(f"backend {backend!r} is not one of auto, pyk4a, pyav")
        self._path = Path(path)
        self._clock = clock
        self._backend = backend
        self._playback: Any = None
        self._recording: Any = None
        self._pyk4a: Any = None
        self._source: Iterator[tuple[int, int, bytes]] | None = None
        self._pending: tuple[int, int, bytes] | None = None
        self._index = 0
        self._ended = False
        self._encoding = "jpeg"
        self._size = (0, 0)
        self._t0: tuple[int, int] | None = None  # (host ns at start, first device us)
        self._start_ns = 0

    @property
    def backend(self) -> str:
        """``pyk4a`` or ``pyav`` once started."""
        return "pyk4a" if self._playback is not None else "pyav"

    @property
    def truncation(self) -> str | None:
        """Why the frames ended early (a cut or damaged file), once read to there (PyAV)."""
        return None if self._recording is None else self._recording.truncation

    def start(self) -> None:
        if self._source is not None:
            return
        if not self._path.is_file():
            raise DeviceError(f"Kinect recording {self._path}: no such file")
        if self._backend == "pyk4a" or (self._backend == "auto" and _pyk4a_importable()):
            self._start_pyk4a()
        else:
            from rig.hardware.k4a_mkv import open_recording

            rec = self._recording = open_recording(self._path)
            self._encoding, self._size = rec.encoding, (rec.width, rec.height)
            self._source = ((t, 0, data) for t, data in rec.frames())
        self._index, self._ended, self._pending, self._t0 = 0, False, None, None
        if self._clock is not None and self._encoding != "jpeg":
            self.stop()  # a capture records the camera's JPEG frames, never re-encoded ones
            raise DeviceError(
                f"Kinect recording {self._path}: BGRA frames; a capture records MJPG, so replay "
                "a recording made with an MJPG colour mode (k4arecorder's default)"
            )
        self._start_ns = self._clock.now_ns() if self._clock is not None else 0

    def _start_pyk4a(self) -> None:
        pyk4a = self._pyk4a = _import_pyk4a()
        playback = pyk4a.PyK4APlayback(self._path)
        try:
            playback.open()
            conf = playback.configuration
        except pyk4a.K4AException as exc:
            raise DeviceError(f"Kinect recording {self._path}: cannot open: {exc!r}") from exc
        fmt = {v[0]: v[1] for v in FORMATS.values()}.get(conf["color_format"].name)
        size = {v[0]: (v[1], h) for h, v in RESOLUTIONS.items()}.get(conf["color_resolution"].name)
        if fmt is None or size is None:
            playback.close()
            raise DeviceError(
                f"Kinect recording {self._path}: colour {conf['color_format'].name} "
                f"{conf['color_resolution'].name} is not supported (need MJPG/BGRA32, 16:9)"
            )
        self._encoding, self._size, self._playback = fmt, size, playback

        def captures() -> Iterator[tuple[int, int, bytes]]:
            while True:
                try:
                    capture = playback.get_next_capture()
                except EOFError:
                    return
                if capture.color is None:
                    continue  # a depth/IR-only capture in a recording with more tracks
                system_ns = int(capture.color_system_timestamp_nsec or 0)
                # MJPG: the encoded JPEG buffer itself; BGRA: raw pixels
                yield int(capture.color_timestamp_usec), system_ns, capture.color.tobytes()

        self._source = captures()

    def _peek(self) -> tuple[int, int, bytes] | None:
        if self._pending is None and not self._ended:
            assert self._source is not None
            self._pending = next(self._source, None)
            self._ended = self._pending is None
        return self._pending

    def read(self, timeout_s: float = 1.0) -> ColorFrame | None:
        if self._source is None:
            raise DeviceError(f"Kinect recording {self._path}: read while stopped")
        nxt = self._peek()
        if nxt is None:
            if self._clock is None:
                return None
            why = f" ({self.truncation})" if self.truncation else ""
            raise DeviceError(
                f"Kinect recording {self._path}: ended after {self._index} frames{why}: the "
                "replayed camera has stopped"
            )
        device_us, system_ns, data = nxt
        if self._clock is None:
            host_ns = system_ns or device_us * 1000
        else:
            if self._t0 is None:
                self._t0 = (self._start_ns, device_us)
            host_ns = self._t0[0] + (device_us - self._t0[1]) * 1000
            deadline_ns = self._clock.now_ns() + int(timeout_s * 1e9)
            if host_ns > deadline_ns:
                self._clock.sleep_until_ns(deadline_ns)
                return None
            self._clock.sleep_until_ns(host_ns)
        self._pending = None
        width, height = self._size
        frame = ColorFrame(self._index, device_us, host_ns, self._encoding, data, width, height)
        self._index += 1
        return frame

    def calibration(self) -> CameraCalibration:
        if self._source is None:
            raise DeviceError(f"Kinect recording {self._path}: calibration while stopped")
        if self._playback is not None:
            return _calibration(self._playback.calibration, self._pyk4a, *self._size)
        if self._recording.calibration is None:
            raise DeviceError(
                f"Kinect recording {self._path}: no intrinsics "
                f"({self._recording.calibration_problem})"
            )
        return self._recording.calibration

    def session_meta(self) -> dict[str, Any]:
        """The recording's colour mode, serial and firmware, for ``/session/meta``."""
        if self._recording is not None:
            return {**self._recording.meta(), "read_by": "pyav"}
        # pyk4a has no call for a recording's tags: PyAV reads them, where the file allows.
        from rig.hardware.k4a_mkv import open_recording

        width, height = self._size
        meta = {"source": "k4arecorder", "path": str(self._path), "width": width}
        meta.update(height=height, encoding=self._encoding)
        try:
            recording = open_recording(self._path)
        except DeviceError as exc:
            meta["tags_unread"] = str(exc)
        else:
            meta.update(recording.meta())
            recording.close()
        return {**meta, "read_by": "pyk4a"}

    def stop(self) -> None:
        playback, self._playback = self._playback, None
        recording, self._recording = self._recording, None
        source, self._source = self._source, None
        if source is not None:
            source.close()  # type: ignore[attr-defined] - a generator
        if playback is not None:
            playback.close()
        if recording is not None:
            recording.close()
