"""``make markers-photos``: what the marker detector makes of real photographs without markers.

One row per frame: scikit-image's photographs (``skimage.data``; the ``dev`` extra installs it)
placed on a camera frame as a camera would give it, plus the JPEG frames of
``markers_photos.images`` (a frame grabbed from the real rig, say). A frame is labelled only when
all five markers are found once each with plausible angles; on these none should be.
See docs/pipeline.md (tuning the markers).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypedDict

import cv2
import numpy as np
from numpy.typing import NDArray
from omegaconf import DictConfig

from pipeline.config import validate_config
from pipeline.extract.detection import compile_config, decode_jpeg, detect_markers
from pipeline.extract.markers import detect_in_jpeg
from rig.config import MARKERS

#: The photographs scikit-image ships with its wheel (``skimage.data``).
PHOTOS = ("astronaut", "coffee", "chelsea", "rocket")


class PhotosSummary(TypedDict):
    """One row per frame (:func:`candidate_rows`)."""

    rows: list[dict[str, Any]]


def as_camera_frame(rgb: NDArray[np.uint8], width: int, height: int, quality: int) -> bytes:
    """``rgb`` scaled to fit a ``width`` x ``height`` frame on mid-grey, as a JPEG."""
    h, w = rgb.shape[:2]
    s = min(width / w, height / h)
    size = (round(w * s), round(h * s))
    image = cv2.resize(np.ascontiguousarray(rgb[:, :, ::-1]), size, interpolation=cv2.INTER_AREA)
    canvas = np.full((height, width, 3), 128, np.uint8)
    y0, x0 = (height - size[1]) // 2, (width - size[0]) // 2
    canvas[y0 : y0 + size[1], x0 : x0 + size[0]] = image
    ok, jpeg = cv2.imencode(".jpg", canvas, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok  # encoding a uint8 BGR image cannot fail
    return jpeg.tobytes()


def photo_frames(width: int, height: int, quality: int) -> dict[str, bytes]:
    """:data:`PHOTOS` as camera frames.

    Raises
    ------
    RuntimeError
        With the install line, when scikit-image is missing.
    """
    try:
        from skimage import data
    except ImportError as exc:
        raise RuntimeError("scikit-image is not installed: pip install -e '.[dev]'") from exc
    return {name: as_camera_frame(getattr(data, name)(), width, height, quality) for name in PHOTOS}


def candidate_rows(frames: Mapping[str, bytes], markers_cfg: Any) -> list[dict[str, Any]]:
    """Per frame: candidates per marker (blobs passing the colour, size and shape tests), the
    markers found, the flags and whether the frame would be labelled."""
    params = compile_config(markers_cfg)
    rows = []
    for name, jpeg in frames.items():
        dets = detect_markers(decode_jpeg(jpeg, params.decode_scale), params, params.decode_scale)
        result = detect_in_jpeg(jpeg, params)
        rows.append(
            {
                "frame": name,
                "candidates": {m: dets[m].n_candidates for m in MARKERS},
                "found": [m for m in MARKERS if result.status.get(m) == "ok"],
                "flags": list(result.flags),
                "label_ok": bool(result.label_ok),
            }
        )
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    """The rows as a markdown table (candidates are counts of blobs)."""
    head = "| frame | " + " | ".join(f"{m} candidates (n)" for m in MARKERS)
    head += " | markers found | labelled |"
    lines = [head, "|---|" + "---:|" * len(MARKERS) + "---|---|"]
    for r in rows:
        counts = " | ".join(str(r["candidates"][m]) for m in MARKERS)
        found = ", ".join(r["found"]) or "none"
        lines.append(f"| {r['frame']} | {counts} | {found} | {'yes' if r['label_ok'] else 'no'} |")
    return "\n".join(lines)


def run(cfg: DictConfig) -> PhotosSummary:
    """The photographs and ``markers_photos.images`` as camera frames, each one's row."""
    typed = validate_config(cfg)
    cam = typed.rig.camera
    frames = photo_frames(int(cam.width), int(cam.height), int(cam.jpeg_quality))
    for name in typed.markers_photos.images:
        path = Path(name)
        data = path.read_bytes()
        if data[:2] != b"\xff\xd8":
            raise ValueError(f"{path}: not a JPEG frame")
        frames[path.name] = data
    return {"rows": candidate_rows(frames, cfg.markers)}


def format_summary(summary: PhotosSummary) -> str:
    """The rows as a markdown table."""
    return format_table(summary["rows"])
