"""The ``markers`` config compiled for the detector, and JPEG decoding at reduced resolution."""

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
