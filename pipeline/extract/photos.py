"""Marker candidates on real photographs that hold no markers: what the detector makes of them.

``python -m pipeline.extract.photos [image.jpg ...]`` (``make markers-photos``) prints one row per
frame: scikit-image's photographs (``skimage.data``: astronaut, coffee, chelsea, rocket; the
``dev`` extra installs it) placed on a camera frame as a camera would give it, plus any JPEG
frames named on the command line (a frame grabbed from the real rig, say). A frame is labelled
only when all five markers are found once each with plausible angles; on these none should be.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline.extract.detection import compile_config, decode_jpeg, detect_markers
from pipeline.extract.markers import detect_in_jpeg
from rig.config import MARKERS

#: The photographs scikit-image ships with its wheel (``skimage.data``).
PHOTOS = ("astronaut", "coffee", "chelsea", "rocket")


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
    ImportError
        With the install line, when scikit-image is missing.
    """
    try:
        from skimage import data
    except ImportError as exc:
        raise ImportError("scikit-image is not installed: pip install -e '.[dev]'") from exc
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


def main(argv: list[str] | None = None) -> int:
    from pipeline.config import compose

    args = sys.argv[1:] if argv is None else argv
    cfg = compose([])
    cam = cfg.rig.camera
    try:
        frames = photo_frames(int(cam.width), int(cam.height), int(cam.jpeg_quality))
        for arg in args:
            path = Path(arg)
            data = path.read_bytes()
            if data[:2] != b"\xff\xd8":
                raise ValueError(f"{path}: not a JPEG frame")
            frames[path.name] = data
    except (ImportError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(format_table(candidate_rows(frames, cfg.markers)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
