"""k4arecorder ``.mkv`` files without the Azure Kinect SDK: the colour track through PyAV.

The colour track's packets demuxed and never decoded, timestamps and intrinsics as the SDK's own
reader gives them; ``av`` is imported when a file is opened. What it follows in the SDK:
docs/hardware.md, "Driver notes".
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from rig.interfaces import CameraCalibration, DeviceError

log = logging.getLogger(__name__)

INSTALL_HINT = "pip install av (PyAV; fibercal's own install includes it)"

#: Recorded FOURCC -> :class:`rig.interfaces.ColorFrame` encoding; NV12 and YUY2 are refused.
ENCODINGS = {"MJPG": "jpeg", "BGRA": "bgra"}
#: Colour heights the project runs (16:9, as :data:`rig.hardware.kinect.RESOLUTIONS`) -> width.
WIDTHS = {720: 1280, 1080: 1920, 1440: 2560, 2160: 3840}

#: ``mode_specific_calibration.c``: output height -> (binned 4:3 calibration image, crop offset).
COLOR_MODES = {
    720: ((1280, 960), (0, 120)),
    1080: ((1920, 1440), (0, 180)),
    1440: ((2560, 1920), (0, 240)),
    1536: ((2048, 1536), (0, 0)),
    2160: ((3840, 2880), (0, 360)),
    3072: ((4096, 3072), (0, 0)),
}
#: The conversion of a legacy 16:9 calibration to the 4:3 one (binned, crop, output).
_LEGACY_16_9 = ((4096, 2304), (0, -384), (4096, 3072))
_MODEL_TYPES = (
    "CALIBRATION_LensDistortionModelBrownConrady",
    "CALIBRATION_LensDistortionModelRational6KT",
)
_F32 = np.float32


class CalibrationUnreadable(ValueError):
    """A ``calibration.json`` that holds no usable colour intrinsics (the message says why)."""


def _scale(
    params: np.ndarray,
    binned: tuple[int, int],
    crop: tuple[int, int],
    output: tuple[int, int],
    pixelized: bool,
) -> np.ndarray:
    """``transformation_get_mode_specific_camera_calibration`` on cx, cy, fx, fy (float32)."""
    p = params.copy()
    cx = _F32(p[0] * _F32(binned[0])) - _F32(crop[0])
    cy = _F32(p[1] * _F32(binned[1])) - _F32(crop[1])
    fx = _F32(p[2] * _F32(binned[0]))
    fy = _F32(p[3] * _F32(binned[1]))
    if pixelized:  # unitized, 0-cornered -> pixels, (0, 0) the centre of the top-left pixel
        p[:4] = (cx - _F32(0.5), cy - _F32(0.5), fx, fy)
    else:
        w, h = _F32(output[0]), _F32(output[1])
        p[:4] = (cx / w, cy / h, fx / w, fy / h)
    return p


def color_calibration(calibration_json: bytes | str, width: int, height: int) -> CameraCalibration:
    """The colour camera's intrinsics for a ``width`` x ``height`` mode, from ``calibration.json``.

    The SDK stores 14 parameters, ``cx cy fx fy k1 k2 k3 k4 k5 k6 codx cody p2 p1``, unitized
    on a 4:3 image (older devices: 16:9); ``D`` gives OpenCV's 8 rational coefficients
    ``k1 k2 p1 p2 k3 k4 k5 k6``.

    Raises
    ------
    CalibrationUnreadable
        Naming what is missing or malformed.
    """
    try:
        doc = json.loads(calibration_json)
        cameras = doc["CalibrationInformation"]["Cameras"]
        colour = next(c for c in cameras if c.get("Location") == "CALIBRATION_CameraLocationPV0")
        intrinsics = colour["Intrinsics"]
        model = intrinsics["ModelType"]
        count = int(intrinsics["ModelParameterCount"])
        values = [float(v) for v in intrinsics["ModelParameters"][:count]]
        raw_w, raw_h = int(colour["SensorWidth"]), int(colour["SensorHeight"])
    except (ValueError, TypeError, KeyError, StopIteration, UnicodeDecodeError) as exc:
        what = "no CALIBRATION_CameraLocationPV0 camera" if isinstance(exc, StopIteration) else exc
        raise CalibrationUnreadable(f"calibration.json: {type(exc).__name__}: {what}") from exc
    if model not in _MODEL_TYPES:
        raise CalibrationUnreadable(f"calibration.json: colour ModelType {model!r} is not known")
    if count != 14 or len(values) != 14:
        raise CalibrationUnreadable(
            f"calibration.json: colour camera has {len(values)} of ModelParameterCount {count} "
            "parameters, expected 14 (cx cy fx fy k1-k6 codx cody p2 p1)"
        )
    if height not in COLOR_MODES:
        raise CalibrationUnreadable(f"no Azure Kinect colour mode is {width}x{height}")
    params = np.asarray(values, _F32)
    if raw_w * 9 // 16 == raw_h:
        params = _scale(params, *_LEGACY_16_9, pixelized=False)
    elif raw_w * 3 // 4 != raw_h:
        raise CalibrationUnreadable(
            f"calibration.json: colour sensor {raw_w}x{raw_h} is neither 16:9 nor 4:3"
        )
    binned, crop = COLOR_MODES[height]
    if binned[0] != width:
        raise CalibrationUnreadable(f"no Azure Kinect colour mode is {width}x{height}")
    p = [float(v) for v in _scale(params, binned, crop, (width, height), pixelized=True)]
    cx, cy, fx, fy = p[:4]
    k1, k2, k3, k4, k5, k6, _codx, _cody, p2, p1 = p[4:14]
    return CameraCalibration(
        width=width,
        height=height,
        K=(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0),
        D=(k1, k2, p1, p2, k3, k4, k5, k6),
        distortion_model="rational_polynomial",
    )


#: What :func:`_segment_end` returns for a Segment whose size was never written.
UNFINISHED = -1


def _segment_end(path: Path) -> int | None:
    """Where the Matroska Segment says it ends (bytes); :data:`UNFINISHED` when its size is
    "unknown", None when the head cannot be parsed.

    k4arecorder writes the Segment's head with an unknown size and the real one when it closes
    the file: a file shorter than that was cut, one still unknown was never closed.
    """
    with path.open("rb") as f:
        head = f.read(64)

    def vint(pos: int, keep_marker: bool) -> tuple[int, int, bool]:
        first = head[pos]
        length = 9 - first.bit_length()
        if not 1 <= length <= 8 or pos + length > len(head):
            raise ValueError("bad EBML length")
        value = first if keep_marker else first & (0xFF >> length)
        for b in head[pos + 1 : pos + length]:
            value = value << 8 | b
        unknown = not keep_marker and value == (1 << (7 * length)) - 1
        return value, pos + length, unknown

    try:
        _, pos, _ = vint(0, keep_marker=True)  # the EBML header's ID
        size, pos, _ = vint(pos, keep_marker=False)
        seg_id, pos = vint(pos + size, keep_marker=True)[:2]
        if seg_id != 0x18538067:
            return None
        seg_size, pos, unknown = vint(pos, keep_marker=False)
    except (ValueError, IndexError):
        return None
    return UNFINISHED if unknown else pos + seg_size


def _import_av() -> Any:
    try:
        import av
    except ImportError as exc:
        raise DeviceError(f"reading Kinect .mkv recordings needs PyAV: {INSTALL_HINT}") from exc
    return av


@dataclass
class K4aRecording:
    """An open k4arecorder file: its colour track's mode, tags and intrinsics.

    Open with :func:`open_recording`; :meth:`frames` yields ``(device_time_us, bytes)`` in file
    order. ``calibration`` is ``None`` when the attachment is missing or unreadable
    (``calibration_problem`` says which); the frames stay readable.
    """

    path: Path
    #: ``K4A_COLOR_MODE`` as k4arecorder writes it, e.g. ``MJPG_720P``.
    color_mode: str
    encoding: str
    width: int
    height: int
    fps: float
    start_offset_ns: int
    #: Every ``K4A_*`` tag of the file and of its colour track.
    tags: dict[str, str]
    calibration: CameraCalibration | None
    calibration_problem: str | None
    #: Set once :meth:`frames` has met the end of a cut or damaged file.
    truncation: str | None = None
    frames_read: int = 0
    _container: Any = field(default=None, repr=False)
    _stream: Any = field(default=None, repr=False)

    def meta(self) -> dict[str, Any]:
        """What a session records about the camera (``/session/meta`` ``camera``)."""
        t = self.tags
        return {
            "source": "k4arecorder",
            "path": str(self.path),
            "color_mode": self.color_mode,
            "encoding": self.encoding,
            "width": self.width,
            "height": self.height,
            "fps": self.fps,
            "serial": t.get("K4A_DEVICE_SERIAL_NUMBER"),
            "color_firmware": t.get("K4A_COLOR_FIRMWARE_VERSION"),
            "depth_firmware": t.get("K4A_DEPTH_FIRMWARE_VERSION"),
            "start_offset_ns": self.start_offset_ns,
            "intrinsics": self.calibration is not None,
            "tags": dict(t),
        }

    def frames(self) -> Iterator[tuple[int, bytes]]:
        """``(device_time_us, data)`` of every colour block, in file order; once."""
        av = _import_av()
        tb = Fraction(self._stream.time_base)
        offset_us = self.start_offset_ns // 1000
        size = self.width * self.height * 4 if self.encoding == "bgra" else None
        packets = self._container.demux(self._stream)
        while True:
            try:
                packet = next(packets)
            except StopIteration:
                break
            except av.error.FFmpegError as exc:
                self.truncation = f"unreadable after frame {self.frames_read}: {exc}"
                break
            if packet.size == 0 or packet.pts is None:
                continue  # the demuxer's closing flush packet
            data = bytes(packet)
            if size is not None and len(data) != size:
                self.truncation = (
                    f"frame {self.frames_read} has {len(data)} bytes, a {self.width}x"
                    f"{self.height} BGRA image has {size}"
                )
                break
            block_ns = packet.pts * tb.numerator * 10**9 // tb.denominator
            self.frames_read += 1
            yield block_ns // 1000 + offset_us, data
        end = _segment_end(self.path)
        actual = self.path.stat().st_size
        if self.truncation is None and end == UNFINISHED:
            self.truncation = (
                f"never closed by k4arecorder (the Segment's size is unknown), after "
                f"{self.frames_read} colour frames"
            )
        elif self.truncation is None and end is not None and actual < end:
            self.truncation = (
                f"cut at {actual} of {end} bytes, after {self.frames_read} colour frames"
            )
        if self.truncation is not None:
            log.warning("%s: %s", self.path, self.truncation)

    def close(self) -> None:
        container, self._container = self._container, None
        if container is not None:
            container.close()


def _color_stream(container: Any) -> Any:
    """The SDK's choice: the track the ``K4A_COLOR_TRACK`` tag targets, else the one named
    ``COLOR`` (FFmpeg hands a track's tags and its name, as ``title``, to its stream)."""
    video = [s for s in container.streams if s.type == "video"]
    tagged = [s for s in video if "K4A_COLOR_TRACK" in s.metadata]
    named = [s for s in video if s.metadata.get("title") == "COLOR"]
    return (tagged or named or [None])[0]


def _calibration_attachment(container: Any) -> bytes | None:
    """The attachment the ``K4A_CALIBRATION_FILE`` tag names, else ``calibration.json``."""
    attachments = [s for s in container.streams if s.type == "attachment"]
    for stream in attachments:
        if "K4A_CALIBRATION_FILE" in stream.metadata or stream.name == "calibration.json":
            return bytes(stream.data)
    return None


def open_recording(path: str | Path) -> K4aRecording:
    """Open a k4arecorder file and check its colour track.

    Raises
    ------
    DeviceError
        One line naming the file and what was expected: no such file, not Matroska, not a
        k4arecorder file (no ``K4A_*`` tags), no colour track, or a colour mode other than MJPG
        or BGRA at 720p, 1080p, 1440p or 2160p.
    """
    path = Path(path)
    if not path.is_file():
        raise DeviceError(f"Kinect recording {path}: no such file")
    av = _import_av()
    try:
        container = av.open(str(path), mode="r")
    except (av.error.FFmpegError, UnicodeDecodeError) as exc:
        if isinstance(exc, OSError):  # permissions, I/O: the file is not the problem
            raise DeviceError(f"Kinect recording {path}: cannot read it ({exc})") from exc
        raise DeviceError(
            f"Kinect recording {path}: not a Matroska file k4arecorder wrote ({exc})"
        ) from exc
    try:
        return _inspect(path, container)
    except BaseException:
        container.close()
        raise


def _inspect(path: Path, container: Any) -> K4aRecording:
    fmt = container.format.name
    if "matroska" not in fmt.split(","):
        raise DeviceError(
            f"Kinect recording {path}: a {fmt} file, expected Matroska (.mkv) from k4arecorder"
        )
    tags = {k: v for k, v in container.metadata.items() if k.startswith("K4A_")}
    for stream in container.streams:
        tags.update({k: v for k, v in stream.metadata.items() if k.startswith("K4A_")})
    if not tags:
        raise DeviceError(
            f"Kinect recording {path}: not a k4arecorder file: no K4A_* tags (expected "
            "K4A_COLOR_MODE, K4A_START_OFFSET_NS, ...)"
        )
    stream = _color_stream(container)
    if stream is None:
        tracks = ", ".join(s.metadata.get("title", s.type) for s in container.streams) or "none"
        raise DeviceError(
            f"Kinect recording {path}: no colour track (tracks: {tracks}); expected a COLOR "
            "track: record with k4arecorder --color-mode other than OFF"
        )
    cc = stream.codec_context
    fourcc = (cc.codec_tag or "").upper() if cc is not None else ""
    width, height = int(cc.width), int(cc.height)
    mode = tags.get("K4A_COLOR_MODE") or f"{fourcc}_{height}P"
    if fourcc not in ENCODINGS or WIDTHS.get(height) != width:
        raise DeviceError(
            f"Kinect recording {path}: colour mode {mode} ({fourcc} {width}x{height}) is not "
            "supported; expected MJPG or BGRA at 720P, 1080P, 1440P or 2160P"
        )
    offset_text = tags.get("K4A_START_OFFSET_NS", "0")
    try:
        start_offset_ns = int(offset_text)
    except ValueError:
        raise DeviceError(
            f"Kinect recording {path}: tag K4A_START_OFFSET_NS {offset_text!r} is not a whole "
            "number of nanoseconds"
        ) from None
    rate = stream.guessed_rate or stream.average_rate
    raw = _calibration_attachment(container)
    calibration, problem = None, None
    if raw is None:
        problem = "no calibration.json attachment"
    else:
        try:
            calibration = color_calibration(raw, width, height)
        except CalibrationUnreadable as exc:
            problem = f"unreadable calibration.json attachment: {exc}"
    if problem is not None:
        log.warning("Kinect recording %s: %s: no intrinsics", path, problem)
    return K4aRecording(
        path=path,
        color_mode=mode,
        encoding=ENCODINGS[fourcc],
        width=width,
        height=height,
        fps=float(rate) if rate else 0.0,
        start_offset_ns=start_offset_ns,
        tags=tags,
        calibration=calibration,
        calibration_problem=problem,
        _container=container,
        _stream=stream,
    )
