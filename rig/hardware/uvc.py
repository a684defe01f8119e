"""A UVC webcam through OpenCV's V4L2 backend (``rig.hardware.camera: uvc``).

MJPG at the configured size and rate or refused; frames kept as the camera's JPEG bytes, a reader
thread so :meth:`UvcCamera.read` never blocks past its timeout. OpenCV is imported in
:meth:`UvcCamera.start`. Bring-up: docs/hardware.md, "A UVC webcam"; backends and clocks:
"Driver notes" there.
"""

from __future__ import annotations

import json
import os
import queue
import threading
import time
from pathlib import Path
from typing import Any

from rig.config import CameraConfig, ColorControls, UvcConfig
from rig.interfaces import CameraCalibration, ColorFrame, DeviceError

#: ``backend`` -> the OpenCV ``VideoCaptureAPIs`` member: V4L2 for devices, FFMPEG for files.
BACKENDS = {"v4l2": "CAP_V4L2", "ffmpeg": "CAP_FFMPEG"}
#: The pixel format asked for: the camera's own JPEG frames, recorded without re-encoding.
FOURCC = "MJPG"
#: Frames the reader may hold for a loop that has not read them yet (a few seconds at 30 fps);
#: beyond it the oldest wait and the camera's own buffers drop frames.
QUEUE_FRAMES = 256
#: V4L2 ``V4L2_CID_EXPOSURE_ABSOLUTE`` counts 100 us (linux/v4l2-controls.h).
V4L2_EXPOSURE_UNIT_US = 100
#: V4L2 ``V4L2_EXPOSURE_MANUAL`` in the ``V4L2_CID_EXPOSURE_AUTO`` menu.
V4L2_EXPOSURE_MANUAL = 1


def _import_cv2() -> Any:
    try:
        import cv2
    except ImportError as exc:  # a core dependency: only a broken install gets here
        raise DeviceError("UVC cameras need OpenCV: pip install opencv-python-headless") from exc
    return cv2


def fourcc_text(code: float) -> str:
    """The four characters of an OpenCV ``CAP_PROP_FOURCC`` value (``"?"`` when unknown)."""
    n = int(code)
    if n <= 0:
        return "?"
    return "".join(chr((n >> (8 * i)) & 0xFF) for i in range(4)).strip("\x00") or "?"


def uvc_source(device: str) -> int | str:
    """``uvc.device`` as OpenCV opens it: an index, or a device path.

    Raises
    ------
    DeviceError
        Naming the key when the value is neither.
    """
    text = str(device).strip()
    if text.isdigit():
        return int(text)
    if text.startswith("/dev/"):
        return text
    raise DeviceError(
        f"rig.hardware.uvc.device: {device!r} is neither a V4L2 index (0) nor a device path "
        "(/dev/video0)"
    )


def load_intrinsics(path: str | Path, width: int, height: int) -> CameraCalibration:
    """The intrinsics ``make camera-intrinsics`` wrote, checked against the camera's size.

    Raises
    ------
    DeviceError
        Naming the file when it is missing, unreadable, or for another size.
    """
    p = Path(path)
    if not p.is_file():
        raise DeviceError(
            f"{p}: no camera intrinsics; run make camera-intrinsics with this camera first "
            "(docs/hardware.md)"
        )
    try:
        doc = json.loads(p.read_text())
        calib = CameraCalibration(
            width=int(doc["width"]),
            height=int(doc["height"]),
            K=tuple(float(v) for v in doc["K"]),
            D=tuple(float(v) for v in doc["D"]),
            distortion_model=str(doc["distortion_model"]),
        )
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DeviceError(f"{p}: not a camera intrinsics file ({exc!r})") from exc
    if len(calib.K) != 9 or len(calib.D) not in (5, 8):
        raise DeviceError(
            f"{p}: K must have 9 values and D 5 or 8, got {len(calib.K)}, {len(calib.D)}"
        )
    if (calib.width, calib.height) != (width, height):
        raise DeviceError(
            f"{p}: intrinsics for {calib.width}x{calib.height}, the camera gives {width}x{height}; "
            "calibrate again at this size"
        )
    return calib


class UvcCamera:
    """:class:`rig.interfaces.Camera` on a UVC webcam (or, ``backend="ffmpeg"``, a video file).

    Parameters
    ----------
    camera
        Size, rate and colour controls (``rig.camera``); the format is always MJPG.
    uvc
        Device, frame timeout and intrinsics file (``rig.hardware.uvc``).
    backend
        ``v4l2`` for a device; ``ffmpeg`` opens ``uvc.device`` as a video file, through the same
        ``cv2.VideoCapture`` calls.
    need_intrinsics
        Refuse to start without ``uvc.intrinsics_path``; off for ``make camera-intrinsics``,
        which writes it.
    """

    def __init__(
        self,
        camera: CameraConfig,
        uvc: UvcConfig,
        *,
        backend: str = "v4l2",
        need_intrinsics: bool = True,
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend: {backend!r} is not one of {list(BACKENDS)}")
        self._camera = camera
        self._uvc = uvc
        self._backend = backend
        self._need_intrinsics = need_intrinsics
        self._name = str(uvc.device)
        self._cap: Any = None
        self._thread: threading.Thread | None = None
        self._frames: queue.Queue[ColorFrame] = queue.Queue(maxsize=QUEUE_FRAMES)
        self._running = threading.Event()
        self._error: str | None = None
        self._calibration: CameraCalibration | None = None
        self._meta: dict[str, Any] = {}

    # -- start ------------------------------------------------------------------------------

    def _source(self) -> int | str:
        if self._backend != "v4l2":
            if not Path(self._name).is_file():
                raise DeviceError(f"UVC camera {self._name}: no such file")
            return self._name
        source = uvc_source(self._name)
        path = f"/dev/video{source}" if isinstance(source, int) else source
        if not os.path.exists(path):
            raise DeviceError(
                f"UVC camera {path}: no such device (v4l2-ctl --list-devices lists the cameras)"
            )
        return source

    def start(self) -> None:
        if self._cap is not None:
            return
        cv2 = _import_cv2()
        source = self._source()
        cap = cv2.VideoCapture(source, getattr(cv2, BACKENDS[self._backend]))
        if not cap.isOpened():
            raise DeviceError(
                f"UVC camera {self._name}: cannot open it (in use by another program, or not a "
                "video capture device)"
            )
        if self._backend == "v4l2":
            # grab() gives up after this long instead of OpenCV's default 10 s.
            cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, self._uvc.frame_timeout_s * 1000.0)
        try:
            self._meta = {"driver": "uvc", "device": self._name, "backend": cap.getBackendName()}
            self._request_mode(cap, cv2)
            self._meta["jpeg"] = self._keep_jpeg(cap, cv2)
            self._meta["controls"] = self._set_controls(cap, cv2, self._camera.controls)
            if self._need_intrinsics:
                self._calibration = load_intrinsics(
                    self._uvc.intrinsics_path, self._camera.width, self._camera.height
                )
        except BaseException:
            cap.release()
            raise
        self._cap = cap
        self._error = None
        self._frames = queue.Queue(maxsize=QUEUE_FRAMES)
        self._running.set()
        self._thread = threading.Thread(target=self._reader, name=f"uvc {self._name}", daemon=True)
        self._thread.start()

    def _request_mode(self, cap: Any, cv2: Any) -> None:
        cam = self._camera
        # FOURCC first: V4L2 re-negotiates the format on each of these sets, size after format.
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*FOURCC))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, cam.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cam.height)
        cap.set(cv2.CAP_PROP_FPS, cam.fps)
        got_fourcc = fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
        got_w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        got_h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        got_fps = float(cap.get(cv2.CAP_PROP_FPS))
        self._meta.update(fourcc=got_fourcc, width=got_w, height=got_h, fps=got_fps)
        # A camera rounds its frame interval (30 fps is 1/30 s, or 30.0003 in some drivers).
        if (
            got_fourcc != FOURCC
            or (got_w, got_h) != (cam.width, cam.height)
            or (abs(got_fps - cam.fps) > 0.01 * cam.fps)
        ):
            raise DeviceError(
                f"UVC camera {self._name}: asked for {FOURCC} {cam.width}x{cam.height} at "
                f"{cam.fps:g} fps, it gives {got_fourcc} {got_w}x{got_h} at {got_fps:g} fps "
                f"(v4l2-ctl -d {self._name} --list-formats-ext lists its modes)"
            )

    def _keep_jpeg(self, cap: Any, cv2: Any) -> str:
        """Ask the backend for undecoded frames; ``device`` when it agrees, else ``re-encoded``.

        V4L2 hands over the driver's buffer with ``CAP_PROP_CONVERT_RGB`` off (``cap_v4l.cpp``'s
        ``retrieveFrame`` copies ``bytesused`` bytes of the dequeued buffer); FFMPEG gives its
        packets with ``CAP_PROP_FORMAT = -1`` (``CONVERT_RGB`` off there means undecoded pixels,
        not packets, so each backend is asked only its own). The reader checks each frame is a
        JPEG.
        """
        if self._backend == "v4l2":
            return "device" if cap.set(cv2.CAP_PROP_CONVERT_RGB, 0) else "re-encoded"
        return "device" if cap.set(cv2.CAP_PROP_FORMAT, -1) else "re-encoded"

    def _set_controls(self, cap: Any, cv2: Any, controls: ColorControls | None) -> dict[str, Any]:
        """Manual exposure and white balance and the gain from config, each read back."""
        if controls is None:
            return {"exposure": "auto", "white_balance": "auto"}
        if self._backend == "v4l2":
            # CAP_PROP_MODE 0 on V4L2: control values in the driver's own units, not
            # normalised to [0, 1) (cap_v4l.cpp's normalizePropRange).
            cap.set(cv2.CAP_PROP_MODE, 0)
        # (what, OpenCV property, value in the driver's units, the config key that asked for it)
        wanted: list[tuple[str, str, float, str]] = []
        if controls.exposure_us is not None:
            exposure = controls.exposure_us / V4L2_EXPOSURE_UNIT_US
            wanted += [
                ("auto_exposure", "CAP_PROP_AUTO_EXPOSURE", V4L2_EXPOSURE_MANUAL, "exposure_us"),
                ("exposure_us", "CAP_PROP_EXPOSURE", exposure, "exposure_us"),
            ]
        if controls.white_balance_k is not None:
            wb = controls.white_balance_k
            wanted += [
                ("auto_white_balance", "CAP_PROP_AUTO_WB", 0, "white_balance_k"),
                ("white_balance_k", "CAP_PROP_WB_TEMPERATURE", wb, "white_balance_k"),
            ]
        if controls.gain is not None:
            wanted.append(("gain", "CAP_PROP_GAIN", controls.gain, "gain"))
        got: dict[str, Any] = {}
        for what, prop, value, key in wanted:
            if not cap.set(getattr(cv2, prop), float(value)):
                raise DeviceError(
                    f"UVC camera {self._name}: refuses {what} = {value:g} ({prop}); set "
                    f"rig.camera.controls.{key}=null to leave the camera's own setting"
                )
            read = float(cap.get(getattr(cv2, prop)))
            got[what] = read * V4L2_EXPOSURE_UNIT_US if what == "exposure_us" else read
        # Not reachable through OpenCV's V4L2 properties: docs/hardware.md gives v4l2-ctl's.
        got["powerline_hz"] = "not set (v4l2-ctl -c power_line_frequency)"
        return got

    # -- frames -----------------------------------------------------------------------------

    def _reader(self) -> None:
        cap = self._cap
        cv2 = _import_cv2()
        index = 0
        last_ns = time.monotonic_ns()
        timeout_ns = int(self._uvc.frame_timeout_s * 1e9)
        quality = [cv2.IMWRITE_JPEG_QUALITY, self._camera.jpeg_quality]
        try:
            while self._running.is_set():
                if not cap.grab():
                    if self._backend != "v4l2":
                        self._error = f"UVC camera {self._name}: no frame after frame {index}"
                        return
                    if time.monotonic_ns() - last_ns > timeout_ns:
                        self._error = (
                            f"UVC camera {self._name}: no frame for "
                            f"{self._uvc.frame_timeout_s:g} s after frame {index} (unplugged?)"
                        )
                        return
                    time.sleep(1.0 / self._camera.fps)  # a failing device: do not spin on it
                    continue
                received_ns = last_ns = time.monotonic_ns()
                stamp_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
                ok, image = cap.retrieve()
                if not ok or image is None:
                    continue  # a corrupt buffer: the next one comes a frame period later
                if image.ndim == 3:  # a backend that decoded after all
                    ok, image = cv2.imencode(".jpg", image, quality)
                data = image.tobytes()
                if data[:2] != b"\xff\xd8":
                    self._error = f"UVC camera {self._name}: frame {index} is not a JPEG"
                    return
                if stamp_ms < 0:
                    self._error = f"UVC camera {self._name}: the backend gives no buffer timestamps"
                    return
                frame = ColorFrame(
                    index=index,
                    device_time_us=round(stamp_ms * 1000.0),
                    host_time_ns=received_ns,
                    encoding="jpeg",
                    data=data,
                    width=self._camera.width,
                    height=self._camera.height,
                )
                while self._running.is_set():
                    try:
                        self._frames.put(frame, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                index += 1
        except Exception as exc:  # OpenCV raises cv2.error from inside grab on a dead device
            self._error = f"UVC camera {self._name}: {exc!r}"

    def read(self, timeout_s: float = 1.0) -> ColorFrame | None:
        """Next frame, ``None`` if none arrived within ``timeout_s``; every frame the camera gave
        comes out before the :class:`DeviceError` that says it stopped."""
        if self._cap is None:
            raise DeviceError(f"UVC camera {self._name}: read while stopped")
        try:
            return (
                self._frames.get(timeout=timeout_s) if timeout_s > 0 else self._frames.get_nowait()
            )
        except queue.Empty:
            pass
        thread = self._thread
        if thread is not None and not thread.is_alive():
            try:  # the last frames may have landed between the get and the check
                return self._frames.get_nowait()
            except queue.Empty:
                raise DeviceError(self._error or f"UVC camera {self._name}: stopped") from None
        return None

    def calibration(self) -> CameraCalibration:
        if self._cap is None:
            raise DeviceError(f"UVC camera {self._name}: calibration while stopped")
        if self._calibration is None:
            raise DeviceError(f"UVC camera {self._name}: started without its intrinsics")
        return self._calibration

    def session_meta(self) -> dict[str, Any]:
        """What the camera was set to and gave: mode, JPEG source, controls as read back."""
        return dict(self._meta)

    def stop(self) -> None:
        cap, self._cap = self._cap, None
        self._running.clear()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=self._uvc.frame_timeout_s + 1.0)
        if cap is not None:
            cap.release()
