"""markers-grab: one frame from the configured camera, written as the image markers-tune reads.

Usage::

    make markers-grab ARGS="rig=hardware"                          # the Kinect
    make markers-grab ARGS="rig=hardware rig.hardware.camera=uvc out=bench.jpg skip=30"
    make markers-grab ARGS="rig=hardware rig.hardware.camera=mkv rig.hardware.mkv_path=a.mkv"
    make markers-tune ARGS="image=outputs/markers-grab/frame.jpg"

``out`` (default ``outputs/markers-grab/frame.jpg``) and ``skip`` (frames passed over first,
default 0) are this tool's own arguments; every other ``key=value`` is a Hydra override, so the
camera is opened exactly as capture opens it: its mode and colour controls from ``rig.camera``,
the driver from ``rig.hardware.camera``. Only the camera is started. An MJPG frame is written
as the camera's own JPEG bytes when ``out`` ends in ``.jpg``; otherwise (or for a BGRA frame)
its pixels are written in ``out``'s format.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException

from pipeline.cli import EXIT_CONFIG, one_line
from pipeline.config import ConfigError, compose, validate_config
from pipeline.extract.frames import image_bytes
from rig.interfaces import ColorFrame, DeviceError

#: No frame for this long after the camera started: it is not sending.
GRAB_TIMEOUT_S = 10.0
_POLL_NS = 10_000_000
#: A configuration the overrides cannot compose (exit 2, as every stage).
CONFIG_ERRORS = (ConfigError, HydraException, OmegaConfBaseException)


def grab(overrides: list[str], out: Path, skip: int = 0) -> ColorFrame:
    """Start the configured rig's camera, pass over ``skip`` frames, write the next to ``out``.

    Raises
    ------
    DeviceError
        The camera would not start, stopped, or sent nothing for :data:`GRAB_TIMEOUT_S`.
    """
    from pipeline.capture import make_rig

    if skip < 0:
        raise ValueError(f"skip={skip}: must be 0 or more")
    typed = validate_config(compose(overrides))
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
            raise OSError(f"out={out}: could not write the frame as {out.suffix or 'an image'}")
    return frame


def main(argv: list[str] | None = None) -> int:
    """Command-line entry: ``out=`` and ``skip=`` are ours, the rest are Hydra overrides."""
    args = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in args):
        print(__doc__)
        return 0
    mine = ("out=", "skip=")
    own = {a.split("=", 1)[0]: a.split("=", 1)[1] for a in args if a.startswith(mine)}
    overrides = [a for a in args if not a.startswith(mine)]
    out = Path(own.get("out", "outputs/markers-grab/frame.jpg"))
    try:
        skip = int(own.get("skip", "0"))
    except ValueError:
        print(f"error: skip={own['skip']}: not a whole number", file=sys.stderr)
        return 2
    try:
        frame = grab(overrides, out, skip)
    except CONFIG_ERRORS as err:
        print(f"error: {one_line(err)}", file=sys.stderr)
        return EXIT_CONFIG
    except (ValueError, OSError, DeviceError) as err:
        print(f"error: {one_line(err)}", file=sys.stderr)
        return 1
    print(f"wrote {out}: frame {frame.index}, {frame.width}x{frame.height} {frame.encoding}")
    print(f'next: make markers-tune ARGS="image={out}"')
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
