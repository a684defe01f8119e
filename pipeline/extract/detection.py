"""Low-level colour-marker detection: HSV masks, blob choice, sub-pixel centre.

Works on an image at ``1/scale`` of the camera resolution (JPEG frames are decoded reduced, which
is much faster) and reports positions in full-resolution pixels (x right, y down). The blob is
chosen on the binary HSV mask; its centre is then the chroma-weighted centroid of a small window
around it, because chroma (max - min of B, G, R) grows linearly with the share of the pixel the
marker covers against the neutral finger and background, so edge pixels count for what they are
and the centre stays sub-pixel even at half resolution.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from omegaconf import DictConfig, OmegaConf

from pipeline.config import MarkersConfig
from rig.config import MARKERS, from_dict, validate

#: ``cv2.imdecode`` flags by reduction factor.
DECODE_FLAGS: dict[int, int] = {
    1: cv2.IMREAD_COLOR,
    2: cv2.IMREAD_REDUCED_COLOR_2,
    4: cv2.IMREAD_REDUCED_COLOR_4,
    8: cv2.IMREAD_REDUCED_COLOR_8,
}


# --------------------------------------------------------------------------------------------
# The ``markers`` config compiled for the detector, and JPEG decoding at reduced resolution.


@dataclass(frozen=True)
class MarkerParams:
    """One marker's thresholds as OpenCV ``inRange`` bounds (uint8 H, S, V)."""

    name: str
    lo: tuple[int, int, int]
    hi: tuple[int, int, int]
    #: Hue range wraps through 179/0 (configured as ``hue: [lo, hi]`` with lo > hi).
    wrap: bool


@dataclass(frozen=True)
class DetectorParams:
    """A validated ``markers`` config in the form the detector uses (picklable, immutable)."""

    markers: tuple[MarkerParams, ...]
    min_area_px: float
    max_area_px: float
    min_circularity: float
    morph_kernel_px: int
    roi_margin_px: int
    flexion_sign: int
    decode_scale: int
    ambiguity_ratio: float
    angle_margin_deg: float
    chroma_floor: float


def compile_config(cfg: Any) -> DetectorParams:
    """Validate a ``markers`` config node and turn it into :class:`DetectorParams`.

    Parameters
    ----------
    cfg
        A composed ``markers`` node (``DictConfig``), a plain dict, a :class:`MarkersConfig`, or
        already-compiled :class:`DetectorParams` (returned as is).

    Raises
    ------
    rig.config.ConfigError
        Naming the key, e.g. ``markers.tip.hue: must lie in 0-179``.
    """
    if isinstance(cfg, DetectorParams):
        return cfg
    if isinstance(cfg, DictConfig):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    if isinstance(cfg, dict):
        cfg = from_dict(MarkersConfig, cfg, "markers")
    validate(cfg, "markers")
    markers = []
    for name in MARKERS:
        t = getattr(cfg, name)
        h_lo, h_hi = (round(float(h)) for h in t.hue)
        s_lo, s_hi = (round(float(v)) for v in t.sat)
        v_lo, v_hi = (round(float(v)) for v in t.val)
        markers.append(MarkerParams(name, (h_lo, s_lo, v_lo), (h_hi, s_hi, v_hi), h_lo > h_hi))
    return DetectorParams(
        markers=tuple(markers),
        min_area_px=float(cfg.min_area_px),
        max_area_px=float(cfg.max_area_px),
        min_circularity=float(cfg.min_circularity),
        morph_kernel_px=int(cfg.morph_kernel_px),
        roi_margin_px=int(cfg.roi_margin_px),
        flexion_sign=int(cfg.flexion_sign),
        decode_scale=int(cfg.decode_scale),
        ambiguity_ratio=float(cfg.ambiguity_ratio),
        angle_margin_deg=float(cfg.angle_margin_deg),
        chroma_floor=float(cfg.chroma_floor),
    )


def decode_jpeg(jpeg_bytes: bytes | NDArray[np.uint8], scale: int) -> NDArray[np.uint8]:
    """Decode a JPEG at ``1/scale`` resolution (libjpeg scales in the DCT, so it is cheaper)."""
    if scale not in DECODE_FLAGS:
        raise ValueError(f"scale must be one of {sorted(DECODE_FLAGS)}, got {scale}")
    buf = np.frombuffer(jpeg_bytes, np.uint8) if isinstance(jpeg_bytes, bytes) else jpeg_bytes
    image = cv2.imdecode(buf, DECODE_FLAGS[scale])
    if image is None:
        raise ValueError("not a decodable JPEG/PNG image")
    return image


OK, MISSING, AMBIGUOUS = "ok", "missing", "ambiguous"

#: Working-scale pixels added around a blob's bounding box for the weighted centroid: covers the
#: anti-aliased rim and JPEG's chroma blur (chroma is stored at half resolution and a reduced
#: decode halves it again); 3 was best on synthetic 720p frames at decode_scale 2.
_REFINE_PAD = 3
#: Share of the window's chroma contrast ignored as floor: keeps JPEG chroma noise and ringing in
#: the window's corners from pulling the centroid towards the window centre.
_PEAK_FRACTION = 0.1
#: Cell size (working pixels) of the coarse occupancy grid of a whole-image search.
_CELL = 8


@dataclass
class MarkerDetection:
    """What the detector found for one marker."""

    status: str  # OK, MISSING or AMBIGUOUS
    xy_px: tuple[float, float] | None = None  # full-resolution centroid of the best blob
    area_px: float = float("nan")  # full-resolution blob area
    n_candidates: int = 0
    score: float = 0.0  # area x circularity of the best blob
    runner_up: float = 0.0  # score of the second-best blob (0 if none)


def hsv_mask(hsv: NDArray[np.uint8], mp: MarkerParams) -> NDArray[np.uint8]:
    """Binary mask (0/255) of the pixels inside one marker's thresholds, hue wrap included."""
    if not mp.wrap:
        return cv2.inRange(hsv, mp.lo, mp.hi)
    upper = cv2.inRange(hsv, mp.lo, (179, mp.hi[1], mp.hi[2]))
    lower = cv2.inRange(hsv, (0, mp.lo[1], mp.lo[2]), mp.hi)
    return cv2.bitwise_or(upper, lower)


def _components(mask: NDArray[np.uint8]) -> tuple[int, Any, NDArray[np.int32], Any]:
    """8-connected components with stats, labelled by Grana's block-based algorithm (BBDT).

    OpenCV's default (Spaghetti) labels the same components in the same order but costs about
    twice as much on the small ROI masks here (its setup dominates a few thousand pixels).
    """
    return cv2.connectedComponentsWithStatsWithAlgorithm(mask, 8, cv2.CV_32S, cv2.CCL_BBDT)


def _kernel(params: DetectorParams, scale: int) -> NDArray[np.uint8] | None:
    k = round(params.morph_kernel_px / scale)
    return None if k <= 1 else cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))


def detect_marker(
    bgr: NDArray[np.uint8],
    hsv: NDArray[np.uint8],
    mp: MarkerParams,
    params: DetectorParams,
    scale: int,
    origin: tuple[int, int] = (0, 0),
) -> MarkerDetection:
    """Find one marker in ``bgr``/``hsv`` (a region of the working image starting at ``origin``).

    Blobs of the HSV mask are kept when their full-resolution area lies in
    ``[min_area_px, max_area_px]`` and their circularity (area over the circle spanning the
    bounding box) reaches ``min_circularity`` and they lie clear of the region's edge; they are
    scored by area x circularity. A runner-up
    scoring ``>= ambiguity_ratio`` of the best makes the result AMBIGUOUS (best blob reported).
    """
    mask = hsv_mask(hsv, mp)
    kernel = _kernel(params, scale)
    if kernel is not None:
        # Opening drops JPEG speckle, closing fills specular holes in a sticker.
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
    n, _, stats, _ = _components(mask)
    if n <= 1:
        return MarkerDetection(MISSING)
    stats = stats[1:]  # (n-1, 5): x, y, w, h, area; row 0 is the background
    area_px = stats[:, cv2.CC_STAT_AREA].astype(np.float64) * scale**2
    side = np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]) * float(scale)
    circularity = np.minimum(area_px / (np.pi / 4.0 * side**2), 1.0)
    # A blob whose refinement window would leave the region is cut by the frame (or ROI) edge:
    # its centre cannot be measured, so it is no candidate (an ROI miss then searches in full).
    x, y = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    h_img, w_img = mask.shape
    inside = (
        (x >= _REFINE_PAD)
        & (y >= _REFINE_PAD)
        & (x + stats[:, cv2.CC_STAT_WIDTH] <= w_img - _REFINE_PAD)
        & (y + stats[:, cv2.CC_STAT_HEIGHT] <= h_img - _REFINE_PAD)
    )
    keep = (
        inside
        & (area_px >= params.min_area_px)
        & (area_px <= params.max_area_px)
        & (circularity >= params.min_circularity)
    )
    if not keep.any():
        return MarkerDetection(MISSING)
    idx = np.flatnonzero(keep)
    score = area_px[idx] * circularity[idx]
    order = np.argsort(-score, kind="stable")
    best = idx[order[0]]
    ambiguous = len(idx) > 1 and score[order[1]] >= params.ambiguity_ratio * score[order[0]]
    x, y = _refine(bgr, stats[best], params.chroma_floor)
    # Pixel i of a 1/s image averages full-res pixels s*i .. s*i + s - 1, centred on s*i + (s-1)/2.
    x_full = scale * (x + origin[0]) + (scale - 1) / 2.0
    y_full = scale * (y + origin[1]) + (scale - 1) / 2.0
    return MarkerDetection(
        AMBIGUOUS if ambiguous else OK,
        (x_full, y_full),
        float(area_px[best]),
        len(idx),
        float(score[order[0]]),
        float(score[order[1]]) if len(idx) > 1 else 0.0,
    )


def search_whole(
    bgr: NDArray[np.uint8],
    hsv: NDArray[np.uint8],
    mp: MarkerParams,
    params: DetectorParams,
    scale: int,
) -> MarkerDetection:
    """:func:`detect_marker` over the whole image, run only in windows around coarse blobs.

    Labelling five full masks costs more than the decode; instead the raw mask is pooled into
    ``_CELL``-pixel cells, the occupied cells are labelled (a tiny image), each group gets a
    window around it (overlapping windows merged), and the windows' results are pooled: best blob
    overall, ambiguous if any runner-up (in its own window or another) scores
    ``>= ambiguity_ratio`` of it.
    """
    mask = hsv_mask(hsv, mp)
    h, w = mask.shape
    cells = cv2.resize(mask, (-(-w // _CELL), -(-h // _CELL)), interpolation=cv2.INTER_AREA)
    n, _, stats, _ = _components((cells > 0).view(np.uint8))
    if n <= 1:
        return MarkerDetection(MISSING)
    grow = _REFINE_PAD + params.morph_kernel_px // scale + 2
    boxes = [
        [
            max(x * _CELL - grow, 0),
            max(y * _CELL - grow, 0),
            min((x + bw) * _CELL + grow, w),
            min((y + bh) * _CELL + grow, h),
        ]
        for x, y, bw, bh, _ in stats[1:].tolist()
    ]
    boxes = _merge_boxes(boxes)
    found = []
    for x0, y0, x1, y1 in boxes:
        det = detect_marker(bgr[y0:y1, x0:x1], hsv[y0:y1, x0:x1], mp, params, scale, (x0, y0))
        if det.status != MISSING:
            found.append(det)
    if not found:
        return MarkerDetection(MISSING)
    found.sort(key=lambda d: -d.score)
    best = found[0]
    runner_up = max(best.runner_up, found[1].score if len(found) > 1 else 0.0)
    status = AMBIGUOUS if runner_up >= params.ambiguity_ratio * best.score else OK
    n_cand = sum(d.n_candidates for d in found)
    return MarkerDetection(status, best.xy_px, best.area_px, n_cand, best.score, runner_up)


def _merge_boxes(boxes: list[list[int]]) -> list[list[int]]:
    """Union overlapping ``[x0, y0, x1, y1]`` boxes until none overlap (few boxes: O(n^2))."""
    merged = True
    while merged and len(boxes) > 1:
        merged = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                a, b = boxes[i], boxes[j]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    boxes[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                    del boxes[j]
                    merged = True
                    break
            if merged:
                break
    return boxes


def _refine(
    bgr: NDArray[np.uint8], stat: NDArray[np.int32], chroma_floor: float
) -> tuple[float, float]:
    """Chroma-weighted centroid of the blob's padded bounding box, in the region's pixels."""
    h, w = bgr.shape[:2]
    x0 = max(int(stat[0]) - _REFINE_PAD, 0)
    y0 = max(int(stat[1]) - _REFINE_PAD, 0)
    x1 = min(int(stat[0] + stat[2]) + _REFINE_PAD, w)
    y1 = min(int(stat[1] + stat[3]) + _REFINE_PAD, h)
    win = bgr[y0:y1, x0:x1]  # (wh, ww, 3)
    chroma = (win.max(axis=2).astype(np.float32) - win.min(axis=2)).astype(np.float32)
    border = np.concatenate([chroma[0], chroma[-1], chroma[1:-1, 0], chroma[1:-1, -1]])
    # Median by sort: np.median's overhead dominates on a border of a few dozen pixels.
    background = float(np.sort(border)[border.size // 2])
    floor = max(chroma_floor, _PEAK_FRACTION * (float(chroma.max()) - background))
    weight = np.maximum(chroma - (background + floor), 0.0)
    m = cv2.moments(weight)
    if m["m00"] <= 0:  # a flat window: fall back to the box centre
        return x0 + (x1 - x0 - 1) / 2.0, y0 + (y1 - y0 - 1) / 2.0
    return x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"]


def detect_markers(
    bgr: NDArray[np.uint8],
    params: DetectorParams,
    scale: int = 1,
    priors_px: dict[str, tuple[float, float]] | None = None,
) -> dict[str, MarkerDetection]:
    """Detect all five markers in a working image at ``1/scale`` resolution.

    Parameters
    ----------
    bgr
        Image ``(H/scale, W/scale, 3)`` uint8.
    priors_px
        Last known full-resolution positions; such a marker is searched only within
        ``roi_margin_px`` of it first, and in the whole image when not found there.
    """
    priors_px = priors_px or {}
    full_hsv: NDArray[np.uint8] | None = None
    h, w = bgr.shape[:2]
    out: dict[str, MarkerDetection] = {}
    for mp in params.markers:
        prior = priors_px.get(mp.name)
        if prior is not None:
            half = (params.roi_margin_px + 0.5 * np.sqrt(params.max_area_px)) / scale
            cx, cy = (prior[0] - (scale - 1) / 2.0) / scale, (prior[1] - (scale - 1) / 2.0) / scale
            x0, y0 = max(int(cx - half), 0), max(int(cy - half), 0)
            x1, y1 = min(int(cx + half) + 1, w), min(int(cy + half) + 1, h)
            if x1 > x0 and y1 > y0:
                roi = bgr[y0:y1, x0:x1]
                det = detect_marker(
                    roi, cv2.cvtColor(roi, cv2.COLOR_BGR2HSV), mp, params, scale, (x0, y0)
                )
                if det.status != MISSING:
                    out[mp.name] = det
                    continue
        if full_hsv is None:
            full_hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        out[mp.name] = search_whole(bgr, full_hsv, mp, params, scale)
    return out
