"""Single frames and frame streams from wherever they are: an image file, a session's MCAP
recording, a k4arecorder ``.mkv`` or a camera, as the encoded bytes the detector decodes.

MJPG frames stay the camera's JPEG bytes; a BGRA frame (a Kinect in BGRA mode) is handed on as
a PNG of its colour channels, which is lossless, so the detector sees the recorded pixels.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from rig.interfaces import ColorFrame

#: Suffixes read as a recording rather than an image.
RECORDINGS = (".mkv", ".mcap", ".partial")


def image_bytes(frame: ColorFrame) -> bytes:
    """The frame as an encoded image: its JPEG bytes, or a PNG of a BGRA frame's pixels."""
    if frame.encoding == "jpeg":
        return frame.data
    if frame.encoding != "bgra":
        raise ValueError(f"frame {frame.index}: encoding {frame.encoding!r} is not jpeg or bgra")
    pixels = np.frombuffer(frame.data, np.uint8).reshape(frame.height, frame.width, 4)
    ok, buf = cv2.imencode(".png", pixels[:, :, :3], [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError(f"frame {frame.index}: could not encode its pixels as PNG")
    return buf.tobytes()


def frame_from_file(path: Path, index: int = 0) -> tuple[bytes, str]:
    """Frame ``index`` of a recording (``.mkv`` or ``.mcap``), or the image file itself.

    Returns the encoded image and a short description (``<file> frame <n>``).

    Raises
    ------
    ValueError
        Naming the file: missing, unreadable, or with fewer than ``index + 1`` frames.
    """
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    if index < 0:
        raise ValueError(f"frame={index}: must be 0 or more")
    if path.suffix.lower() == ".mkv":
        return _mkv_frame(path, index)
    if path.suffix.lower() in RECORDINGS:
        return _mcap_frame(path, index)
    if index:
        raise ValueError(f"frame={index}: {path} is an image, not a recording (.mkv or .mcap)")
    return path.read_bytes(), str(path)


def _mkv_frame(path: Path, index: int) -> tuple[bytes, str]:
    from rig.hardware.kinect import KinectPlayback

    camera = KinectPlayback(path)
    camera.start()
    try:
        seen = 0
        while (frame := camera.read()) is not None:
            if frame.index == index:
                return image_bytes(frame), f"{path} frame {index}"
            seen += 1
    finally:
        camera.stop()
    raise ValueError(f"{path}: frame={index}, but the recording has {seen} colour frames")


def _mcap_frame(path: Path, index: int) -> tuple[bytes, str]:
    from pipeline.recording.reader import RecordingScan
    from pipeline.recording.records import TOPIC_COLOR_META, RecordingError

    seen = 0
    try:
        for frame in RecordingScan(path, tables=(TOPIC_COLOR_META,)):
            if frame.index == index:
                return frame.jpeg, f"{path} frame {index}"
            seen += 1
    except RecordingError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    raise ValueError(f"{path}: frame={index}, but the recording has {seen} camera frames")
