"""``make markers-grab``: one frame from the configured camera, the image markers-tune reads.

The camera is opened exactly as capture opens it (``rig.camera``, ``rig.hardware.camera``) and
alone; ``markers_grab.skip`` frames are passed over and the next is written to
``markers_grab.out_path``: an MJPG frame as the camera's own JPEG bytes for ``.jpg``, otherwise
its pixels in that file's format. See docs/pipeline.md (tuning the markers).
"""

from __future__ import annotations

from pathlib import Path
from typing import TypedDict

import cv2
import numpy as np
from omegaconf import DictConfig

from pipeline.config import validate_config
from pipeline.extract.frames import image_bytes
from rig.interfaces import ColorFrame, DeviceError

#: No frame for this long after the camera started: it is not sending.
GRAB_TIMEOUT_S = 10.0
_POLL_NS = 10_000_000


class GrabSummary(TypedDict):
    """The file written and the frame it holds."""

    out_path: str
    index: int
    width: int
    height: int
    encoding: str


def grab(cfg: DictConfig, out: Path, skip: int = 0) -> ColorFrame:
    """Start ``cfg``'s rig's camera, pass over ``skip`` frames, write the next to ``out``.

    Raises
    ------
    DeviceError
        The camera would not start, stopped, or sent nothing for :data:`GRAB_TIMEOUT_S`.
    """
    from pipeline.capture import make_rig

    if skip < 0:
        raise ValueError(f"markers_grab.skip: {skip}, must be 0 or more")
    typed = validate_config(cfg)
    rig = make_rig(typed.rig)
    camera, clock = rig.camera, rig.clock
    camera.start()
    try:
        deadline_ns = clock.now_ns() + int(GRAB_TIMEOUT_S * 1e9)
        seen = 0
        while True:
            frame = camera.read(timeout_s=0.1)
            if frame is None:
                if clock.now_ns() > deadline_ns:
                    raise DeviceError(
                        f"camera ({typed.rig.name}): no frame within {GRAB_TIMEOUT_S:g} s "
                        f"after {seen} frames"
                    )
                clock.sleep_until_ns(clock.now_ns() + _POLL_NS)  # the twin's time moves on
                continue
            if seen == skip:
                break
            seen += 1
    finally:
        camera.stop()
    out.parent.mkdir(parents=True, exist_ok=True)
    if frame.encoding == "jpeg" and out.suffix.lower() in (".jpg", ".jpeg"):
        out.write_bytes(frame.data)
    else:
        data = image_bytes(frame)
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if image is None or not cv2.imwrite(str(out), image):
            raise OSError(
                f"markers_grab.out_path={out}: could not write the frame as "
                f"{out.suffix or 'an image'}"
            )
    return frame


def run(cfg: DictConfig) -> GrabSummary:
    """Grab one frame as ``markers_grab`` says; return what was written."""
    own = validate_config(cfg).markers_grab
    out = Path(own.out_path)
    frame = grab(cfg, out, own.skip)
    return {
        "out_path": str(out),
        "index": frame.index,
        "width": frame.width,
        "height": frame.height,
        "encoding": frame.encoding,
    }


def format_summary(summary: GrabSummary) -> str:
    """The file and frame, and the markers-tune line that reads it."""
    out = summary["out_path"]
    return (
        f"wrote {out}: frame {summary['index']}, {summary['width']}x{summary['height']} "
        f"{summary['encoding']}\n"
        f'next: make markers-tune ARGS="markers_tune.image={out}"'
    )
