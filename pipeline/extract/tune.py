"""markers-tune: show each marker's HSV mask and the detections on one frame, to set thresholds.

Usage::

    python -m pipeline.extract.tune image=frame.jpg [out=tune.png] [markers.tip.hue=[140,160] ...]
    make markers-tune ARGS="image=frame.jpg markers.base.sat=[100,255]"
    make markers-tune ARGS="image=bench.mkv frame=30"      # a frame of a k4arecorder recording
    make markers-tune ARGS="image=data/raw/s1.mcap frame=30"   # or of a session

``image`` is a JPEG or PNG, or a recording (``.mkv`` from k4arecorder, a session's ``.mcap``)
with ``frame`` its frame index (default 0); ``make markers-grab`` grabs one from the camera.
``image``, ``frame`` and ``out`` are this tool's own arguments; every other ``key=value`` is a
Hydra override of ``configs/config.yaml``, so thresholds tried here are written the same way in
``configs/markers/<name>.yaml`` or on any stage's command line. The PNG shows the frame with a
cross, label and status per marker, the joint angles and flags, and below it every marker's mask
(pixels inside its HSV thresholds, after nothing else) in the marker's colour.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline.cli import one_line
from pipeline.config import ConfigError, MarkersConfig, compose, validate_config
from pipeline.extract.detection import compile_config, hsv_mask
from pipeline.extract.frames import frame_from_file
from pipeline.extract.grab import CONFIG_ERRORS
from pipeline.extract.markers import FrameResult, detect_in_jpeg
from rig.config import MARKERS
from rig.interfaces import DeviceError

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_STATUS_BGR = {"ok": (60, 220, 60), "missing": (40, 40, 230), "ambiguous": (0, 200, 255)}


def _pair(values) -> str:
    return "[" + ",".join(f"{float(v):g}" for v in values) + "]"


def render_tuning(
    image_bgr: NDArray[np.uint8],
    result: FrameResult,
    masks: dict[str, NDArray[np.uint8]],
    cfg: MarkersConfig,
    marker_bgr: dict[str, tuple[int, int, int]],
) -> NDArray[np.uint8]:
    """Compose the tuning sheet: annotated frame on top, one mask panel per marker below.

    Each mask is drawn in its marker's colour (``rig.markers.<name>.bgr``) on black.
    """
    h, w = image_bgr.shape[:2]
    top = image_bgr.copy()
    for name in MARKERS:
        xy = result.centroids_px[name]
        colour = _STATUS_BGR.get(result.status.get(name, "missing"), (255, 255, 255))
        if xy is None:
            continue
        p = (round(float(xy[0])), round(float(xy[1])))
        cv2.drawMarker(top, p, colour, cv2.MARKER_CROSS, 24, 1, cv2.LINE_AA)
        label = f"{name} {result.status[name]} {result.areas_px[name]:.0f}px"
        cv2.putText(top, label, (p[0] + 10, p[1] - 10), _FONT, 0.45, colour, 1, cv2.LINE_AA)
    dip, pip, mcp, total = result.angles_deg
    lines = [
        f"dip {dip:6.2f}  pip {pip:6.2f}  mcp {mcp:6.2f}  total {total:6.2f} deg",
        f"label_ok {result.label_ok}   flags: {', '.join(result.flags) or 'none'}",
    ]
    for i, text in enumerate(lines):
        cv2.putText(top, text, (10, 28 + 26 * i), _FONT, 0.7, (255, 255, 255), 2, cv2.LINE_AA)
    panel_w = w // len(MARKERS)
    panel_h = round(h * panel_w / w)
    panels = []
    for name in MARKERS:
        # Thicken before shrinking 5x, so a sticker-sized blob (or stray speck) stays visible.
        thick = cv2.dilate(masks[name], np.ones((9, 9), np.uint8))
        small = cv2.resize(thick, (panel_w, panel_h), interpolation=cv2.INTER_AREA)
        colour = np.array(marker_bgr[name], np.float32)
        panel = (small[..., None].astype(np.float32) / 255.0 * colour).astype(np.uint8)
        t = getattr(cfg, name)
        text = f"{name} H{_pair(t.hue)} S{_pair(t.sat)} V{_pair(t.val)}"
        cv2.putText(panel, text, (4, 14), _FONT, 0.38, (255, 255, 255), 1, cv2.LINE_AA)
        cv2.rectangle(panel, (0, 0), (panel_w - 1, panel_h - 1), (90, 90, 90), 1)
        panels.append(panel)
    bottom = np.hstack(panels)
    bottom = cv2.copyMakeBorder(bottom, 0, 0, 0, w - bottom.shape[1], cv2.BORDER_CONSTANT)
    return np.vstack([top, bottom])


def tune(image_path: Path, out_path: Path, overrides: list[str], frame: int = 0) -> FrameResult:
    """Detect markers in one image (or frame ``frame`` of a recording) with the composed config
    and write the tuning PNG."""
    cfg = compose(overrides)
    typed = validate_config(cfg)
    data, _ = frame_from_file(image_path, frame)
    # The same reduced decode and detector the extract stage runs.
    result = detect_in_jpeg(data, cfg.markers, hard_stops_deg=typed.rig.finger.hard_stops_deg)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"image={image_path}: not a readable JPEG/PNG")
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    masks = {mp.name: hsv_mask(hsv, mp) for mp in compile_config(cfg.markers).markers}
    colours = {m: tuple(int(c) for c in getattr(typed.rig.markers, m).bgr) for m in MARKERS}
    sheet = render_tuning(image, result, masks, typed.markers, colours)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_path), sheet):
        raise OSError(f"out={out_path}: could not write the PNG")
    return result


def main(argv: list[str] | None = None) -> int:
    """Command-line entry: ``image=`` and ``out=`` are ours, the rest are Hydra overrides."""
    args = list(sys.argv[1:] if argv is None else argv)
    mine = ("image=", "out=", "frame=")
    own = {a.split("=", 1)[0]: a.split("=", 1)[1] for a in args if a.startswith(mine)}
    overrides = [a for a in args if not a.startswith(mine)]
    if "image" not in own or any(a in ("-h", "--help") for a in args):
        print(__doc__)
        return 2
    image = Path(own["image"])
    try:
        frame = int(own.get("frame", "0"))
    except ValueError:
        print(f"error: markers-tune: frame={own['frame']}: not a whole number", file=sys.stderr)
        return 2
    default_out = f"outputs/markers-tune/{image.stem}" + (f"-{frame}" if frame else "") + ".png"
    out = Path(own.get("out", default_out))
    try:
        result = tune(image, out, overrides, frame)
    except (ConfigError, ValueError, OSError, DeviceError, *CONFIG_ERRORS) as err:
        print(f"error: markers-tune: {one_line(err)}", file=sys.stderr)
        return 1
    dip, pip, mcp, total = result.angles_deg
    print(f"wrote {out}")
    print(f"dip {dip:.2f} pip {pip:.2f} mcp {mcp:.2f} total {total:.2f} deg; flags: {result.flags}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
