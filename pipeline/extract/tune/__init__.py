"""``make markers-tune``: each marker's HSV mask and the detections on one frame, to set thresholds.

``markers_tune.image`` is a JPEG or PNG, or a recording (a k4arecorder ``.mkv``, a session's
``.mcap``) with ``markers_tune.frame`` its frame index; the ``markers.*`` thresholds given beside
it are tried as any stage would read them. The PNG shows the frame with a cross, label and status
per marker, the joint angles and flags, and below it every marker's mask in its colour.
See docs/pipeline.md (tuning the markers).
"""

from __future__ import annotations

from pathlib import Path
from typing import TypedDict

import cv2
import numpy as np
from numpy.typing import NDArray
from omegaconf import DictConfig

from pipeline.config import ConfigError, MarkersConfig, validate_config
from pipeline.extract.detection import compile_config, hsv_mask
from pipeline.extract.frames import frame_from_file
from pipeline.extract.markers import FrameResult, detect_in_jpeg
from rig.config import MARKERS

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_STATUS_BGR = {"ok": (60, 220, 60), "missing": (40, 40, 230), "ambiguous": (0, 200, 255)}


class TuneSummary(TypedDict):
    """The sheet written and what the detector made of the frame."""

    out_path: str
    image: str
    frame: int
    angles_deg: list[float]
    flags: list[str]
    label_ok: bool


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


def tune(cfg: DictConfig, image_path: Path, out_path: Path, frame: int = 0) -> FrameResult:
    """Detect markers in one image (or frame ``frame`` of a recording) with the composed
    ``cfg`` and write the tuning PNG."""
    typed = validate_config(cfg)
    data, _ = frame_from_file(image_path, frame)
    # The same reduced decode and detector the extract stage runs.
    result = detect_in_jpeg(data, cfg.markers, hard_stops_deg=typed.rig.finger.hard_stops_deg)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"markers_tune.image={image_path}: not a readable JPEG/PNG")
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    masks = {mp.name: hsv_mask(hsv, mp) for mp in compile_config(cfg.markers).markers}
    colours = {m: tuple(int(c) for c in getattr(typed.rig.markers, m).bgr) for m in MARKERS}
    sheet = render_tuning(image, result, masks, typed.markers, colours)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_path), sheet):
        raise OSError(f"markers_tune.out_path={out_path}: could not write the PNG")
    return result


def run(cfg: DictConfig) -> TuneSummary:
    """Write the tuning sheet of ``markers_tune.image``; return what was detected."""
    own = validate_config(cfg).markers_tune
    if own.image is None:
        raise ConfigError(
            "markers_tune.image: missing: a JPEG/PNG or a recording (.mkv, .mcap), "
            "e.g. markers_tune.image=frame.jpg"
        )
    image = Path(own.image)
    default_out = f"outputs/markers-tune/{image.stem}" + (f"-{own.frame}" if own.frame else "")
    out = Path(own.out_path or default_out + ".png")
    result = tune(cfg, image, out, own.frame)
    return {
        "out_path": str(out),
        "image": str(image),
        "frame": own.frame,
        "angles_deg": [float(a) for a in result.angles_deg],
        "flags": list(result.flags),
        "label_ok": bool(result.label_ok),
    }


def format_summary(summary: TuneSummary) -> str:
    """The sheet's path, the joint angles and the flags."""
    dip, pip, mcp, total = summary["angles_deg"]
    return (
        f"wrote {summary['out_path']}\n"
        f"dip {dip:.2f} pip {pip:.2f} mcp {mcp:.2f} total {total:.2f} deg; "
        f"flags: {tuple(summary['flags'])}"
    )
