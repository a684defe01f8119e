"""Camera frames with the detected markers, the finger's links and its joint angles drawn.

The live view decodes a frame at the markers' ``decode_scale`` (half resolution by default),
detects the markers there with the extract stage's :class:`~pipeline.extract.markers.MarkerTracker`,
draws on that image with OpenCV and encodes it again as JPEG.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import cv2
import numpy as np

from pipeline.extract.detection import decode_jpeg
from pipeline.extract.markers import FrameResult, MarkerTracker
from rig.config import JOINTS, MARKERS

_WHITE = (255, 255, 255)
_BLACK = (0, 0, 0)
_RED = (40, 40, 230)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


class FrameAnnotator:
    """Detect and draw on one frame after another (the tracker follows the markers).

    Parameters
    ----------
    markers_cfg
        The ``markers`` config (thresholds, ``decode_scale``).
    marker_bgr
        Fill colour of each marker's ring, by marker name (``rig.markers.<name>.bgr``).
    hard_stops_deg
        ``rig.finger.hard_stops_deg``, for the implausible-angle flag.
    jpeg_quality
        Of the annotated image.
    """

    def __init__(
        self,
        markers_cfg: Any,
        marker_bgr: dict[str, tuple[int, int, int]],
        hard_stops_deg: Any = None,
        jpeg_quality: int = 80,
    ) -> None:
        self.tracker = MarkerTracker(markers_cfg, hard_stops_deg)
        self.scale = int(self.tracker.params.decode_scale)
        self.marker_bgr = marker_bgr
        self.jpeg_quality = int(jpeg_quality)

    def annotate(self, jpeg: bytes) -> tuple[bytes, FrameResult]:
        """The annotated JPEG (at ``1/scale`` of the frame) and the detection it shows."""
        image = decode_jpeg(jpeg, self.scale)
        result = self.tracker.update(image, self.scale)
        draw(image, result, self.scale, self.marker_bgr)
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise ValueError("annotated frame does not encode as JPEG")
        return buf.tobytes(), result


def draw(
    image: np.ndarray, result: FrameResult, scale: int, marker_bgr: dict[str, Any]
) -> np.ndarray:
    """Draw ``result`` (full-resolution pixels) onto ``image`` (at ``1/scale``), in place."""
    h = image.shape[0]
    thick = max(1, round(h / 360))
    pts: list[tuple[int, int] | None] = []
    for name in MARKERS:
        xy = result.centroids_px.get(name)
        pts.append(None if xy is None else (round(xy[0] / scale), round(xy[1] / scale)))
    for a, b in itertools.pairwise(pts):
        if a is not None and b is not None:
            cv2.line(image, a, b, _WHITE, thick, cv2.LINE_AA)
    for i, (name, p) in enumerate(zip(MARKERS, pts, strict=True)):
        if p is None:
            continue
        area = result.areas_px.get(name, math.nan)
        r = max(4, round(math.sqrt(area / math.pi) / scale) + 3) if math.isfinite(area) else 6
        bad = result.status.get(name, "ok") != "ok"
        cv2.circle(image, p, r + thick, _RED if bad else _WHITE, thick + 1, cv2.LINE_AA)
        colour = tuple(int(c) for c in marker_bgr.get(name, _WHITE))
        cv2.circle(image, p, r, colour, thick, cv2.LINE_AA)
        # Names above and below in turn: the distal markers sit close together.
        y = p[1] - r - 4 if i % 2 == 0 else p[1] + r + round(14 * h / 360)
        _text(image, name, (p[0] - r, y), 0.4 * h / 360, thick)
    names = (*JOINTS, "total")
    parts = [
        f"{n} {a:5.1f}" if math.isfinite(a) else f"{n}  --"
        for n, a in zip(names, result.angles_deg, strict=True)
    ]
    size = 0.55 * h / 360
    _text(image, "   ".join(parts) + " deg", (8, round(24 * h / 360)), size, thick)
    if result.flags:
        flags = ", ".join(result.flags)
        _text(image, flags, (8, round(48 * h / 360)), size, thick, _RED)
    return image


def _text(
    image: np.ndarray,
    text: str,
    org: tuple[int, int],
    size: float,
    thick: int,
    colour: tuple[int, int, int] = _WHITE,
) -> None:
    cv2.putText(image, text, org, _FONT, size, _BLACK, thick + 1, cv2.LINE_AA)
    cv2.putText(image, text, org, _FONT, size, colour, thick, cv2.LINE_AA)
