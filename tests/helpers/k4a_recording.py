"""Writes Matroska files laid out as k4arecorder lays them out, for the ``.mkv`` reader's tests.

A test helper, not a recorder: the EBML elements Azure-Kinect-Sensor-SDK
``src/record/sdk/record.cpp`` writes for a colour track (``V_MS/VFW/FOURCC`` with a
BITMAPINFOHEADER, ``DefaultDuration``, 1 us TimecodeScale), the ``calibration.json`` attachment,
the ``K4A_*`` tags (global, and on the track through ``TagTrackUID``) and clusters of
SimpleBlocks, with the Segment's size written as k4arecorder writes it on close. Only what
the tests vary is a parameter: the colour mode, the frames, the tags, the attachment.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

ASSETS = Path(__file__).resolve().parents[1] / "assets"
#: A real k4arecorder file (pyk4a's test asset; tests/assets/LICENSE.pyk4a).
REAL_RECORDING = ASSETS / "k4a_recording.mkv"
#: The Azure Kinect SDK's own unit-test calibration (tests/assets/LICENSE.azure-kinect-sdk).
SDK_CALIBRATION = ASSETS / "k4a_sdk_ut_calibration.json"

COLOR_UID = 226376802450399186
DEPTH_UID = 455224094056465970
ATTACHMENT_UID = 5820426071264214211


def _vint_size(n: int) -> bytes:
    for length in range(1, 9):
        if n < (1 << (7 * length)) - 1:
            return (n | (1 << (7 * length))).to_bytes(length, "big")
    raise ValueError(n)


def _el(element_id: int, payload: bytes) -> bytes:
    return element_id.to_bytes((element_id.bit_length() + 7) // 8, "big") + (
        _vint_size(len(payload)) + payload
    )


def _uint(element_id: int, value: int) -> bytes:
    return _el(element_id, value.to_bytes(max(1, (value.bit_length() + 7) // 8), "big"))


def _str(element_id: int, value: str) -> bytes:
    return _el(element_id, value.encode())


def _bitmapinfoheader(width: int, height: int, fourcc: str, bits: int) -> bytes:
    code = struct.unpack("<I", fourcc.encode())[0]
    return struct.pack(
        "<IiiHHIIiiII", 40, width, height, 1, bits, code, width * height * bits // 8, 0, 0, 0, 0
    )


def _track(number: int, uid: int, name: str, width: int, height: int, fourcc: str, fps: int):
    video = _uint(0xB0, width) + _uint(0xBA, height)
    bits = 32 if fourcc == "BGRA" else 16 if fourcc == "b16g" else 24
    return _el(
        0xAE,
        _uint(0xD7, number)
        + _uint(0x73C5, uid)
        + _uint(0x83, 1)  # video
        + _str(0x86, "V_MS/VFW/FOURCC")
        + _el(0x63A2, _bitmapinfoheader(width, height, fourcc, bits))
        + _str(0x536E, name)
        + _uint(0x9C, 0)  # no lacing
        + _uint(0x23E383, 1_000_000_000 // fps)
        + _el(0xE0, video),
    )


def _tag(name: str, value: str, track_uid: int | None = None, attach_uid: int | None = None):
    targets = b""
    if track_uid is not None:
        targets = _str(0x63CA, "TRACK") + _uint(0x63C5, track_uid)
    elif attach_uid is not None:
        targets = _str(0x63CA, "ATTACHMENT") + _uint(0x63C6, attach_uid)
    simple = _el(0x67C8, _str(0x45A3, name) + _str(0x4487, value))
    return _el(0x7373, _el(0x63C0, targets) + simple)


def real_calibration_json() -> bytes:
    """The ``calibration.json`` attached to :data:`REAL_RECORDING`."""
    import av

    with av.open(str(REAL_RECORDING)) as container:
        (attachment,) = [s for s in container.streams if s.type == "attachment"]
        return bytes(attachment.data)


def jpeg_frames(n: int, width: int = 1280, height: int = 720, seed: int = 0) -> list[bytes]:
    """``n`` small-noise JPEGs of one size (distinct bytes, so frame order is checkable)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        img = rng.integers(0, 255, (height // 16, width // 16, 3), dtype=np.uint8)
        big = cv2.resize(img, (width, height), interpolation=cv2.INTER_NEAREST)
        ok, buf = cv2.imencode(".jpg", big, [cv2.IMWRITE_JPEG_QUALITY, 80])
        assert ok
        out.append(buf.tobytes())
    return out


def write_k4a_mkv(
    path: Path,
    frames: Sequence[bytes],
    *,
    fourcc: str = "MJPG",
    width: int = 1280,
    height: int = 720,
    fps: int = 30,
    start_offset_ns: int = 336_277_000,
    first_block_us: int = 0,
    calibration: bytes | None = None,
    attachment: bool = True,
    color_track: bool = True,
    color_mode: str | None = None,
    extra_tags: dict[str, str] | None = None,
    k4a_tags: bool = True,
    frames_per_cluster: int = 1,
    closed: bool = True,
) -> Path:
    """Write a k4arecorder-like file: frame ``i`` at block time ``first_block_us + i / fps``.

    ``calibration`` is the ``calibration.json`` attachment (default: the real recording's;
    ``attachment=False`` writes none); ``color_track=False`` writes a depth track instead of
    the colour one; ``closed=False`` leaves the Segment's size unknown. A block's time relative
    to its cluster is an int16 of 1 us units, so a cluster holds at most 32 ms of blocks, as
    k4arecorder's do.
    """
    if calibration is None:
        calibration = real_calibration_json()
    header = _el(
        0x1A45DFA3,
        _uint(0x4286, 1)
        + _uint(0x42F7, 1)
        + _uint(0x42F2, 4)
        + _uint(0x42F3, 8)
        + _str(0x4282, "matroska")
        + _uint(0x4287, 2)
        + _uint(0x4285, 2),
    )
    info = _el(
        0x1549A966,
        _uint(0x2AD7B1, 1000)  # TimecodeScale: 1 us, as k4arecorder
        + _str(0x4D80, "libmatroska-1.4.9")
        + _str(0x5741, "k4arecorder-like test writer")
        + _str(0x7BA9, "Azure Kinect"),
    )
    mode = color_mode or f"{fourcc}_{height}P"
    if color_track:
        tracks = _el(0x1654AE6B, _track(1, COLOR_UID, "COLOR", width, height, fourcc, fps))
    else:
        tracks = _el(0x1654AE6B, _track(1, DEPTH_UID, "DEPTH", 640, 576, "b16g", fps))
    body = info + tracks
    if attachment:
        attached = _el(
            0x61A7,
            _str(0x466E, "calibration.json")
            + _str(0x4660, "application/octet-stream")
            + _el(0x465C, calibration)
            + _uint(0x46AE, ATTACHMENT_UID),
        )
        body += _el(0x1941A469, attached)
    tags = b""
    if k4a_tags:
        tags += _tag("K4A_START_OFFSET_NS", str(start_offset_ns))
        tags += _tag("K4A_DEVICE_SERIAL_NUMBER", "000123456789")
        tags += _tag("K4A_COLOR_FIRMWARE_VERSION", "1.6.110")
        tags += _tag("K4A_DEPTH_FIRMWARE_VERSION", "1.6.79")
        if color_track:
            tags += _tag("K4A_COLOR_TRACK", str(COLOR_UID), track_uid=COLOR_UID)
            tags += _tag("K4A_COLOR_MODE", mode, track_uid=COLOR_UID)
        else:
            tags += _tag("K4A_DEPTH_MODE", "NFOV_UNBINNED")
            tags += _tag("K4A_DEPTH_TRACK", str(DEPTH_UID), track_uid=DEPTH_UID)
        tags += _tag("K4A_CALIBRATION_FILE", "calibration.json", attach_uid=ATTACHMENT_UID)
    for name, value in (extra_tags or {}).items():
        tags += _tag(name, value)
    if tags:
        body += _el(0x1254C367, tags)
    period_us = 1_000_000 // fps
    for start in range(0, len(frames), frames_per_cluster):
        cluster_us = first_block_us + start * period_us
        blocks = b""
        for i in range(start, min(start + frames_per_cluster, len(frames))):
            relative = (i - start) * period_us
            assert relative < 2**15, "a cluster spans more than 32 ms"
            blocks += _el(0xA3, b"\x81" + struct.pack(">hB", relative, 0x80) + frames[i])
        body += _el(0x1F43B675, _uint(0xE7, cluster_us) + blocks)
    segment = _el(0x18538067, body)
    if not closed:  # as k4arecorder leaves a file it never closed: the Segment's size unknown
        segment = (0x18538067).to_bytes(4, "big") + b"\x01" + b"\xff" * 7 + body
    path.write_bytes(header + segment)
    return path
