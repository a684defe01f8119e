"""Synthetic Kinect frames of the marked finger, for the marker tests and benchmark.

The finger's marker positions come from :func:`rig.kinematics.forward_kinematics` at known joint
angles and go through the rig's pinhole (fx, fy, cx, cy, finger plane at ``distance_mm``). The
finger's x axis maps to image +x and its z axis to image -y, so flexion (tip towards -z, the palm)
bends the finger down the image: the ``flexion_sign: 1`` convention of ``configs/markers``.
Markers are filled anti-aliased circles at sub-pixel positions in the rig's BGR colours, on a grey
background with a lighting gradient and a light-grey finger body, plus Gaussian noise; frames are
JPEG-encoded like the camera's MJPG stream.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from rig.config import MARKERS, RigConfig, default_rig
from rig.kinematics import forward_kinematics

#: Sub-pixel bits for cv2 drawing (1/16 px).
SHIFT_BITS = 4


@dataclass
class SyntheticFrame:
    """One rendered frame and its truth."""

    image_bgr: NDArray[np.uint8]  # (H, W, 3)
    centres_px: NDArray[np.float64]  # (5, 2) true marker centres, x right, y down
    angles_deg: tuple[float, float, float]  # dip, pip, mcp
    jpeg: bytes = field(default=b"", repr=False)


def project_markers(
    dip_deg: float,
    pip_deg: float,
    mcp_deg: float,
    rig: RigConfig | None = None,
    base_px: tuple[float, float] = (470.0, 230.0),
) -> NDArray[np.float64]:
    """Image positions of the five markers, shape ``(5, 2)``, base placed at ``base_px``."""
    rig = rig or default_rig()
    cam = rig.camera
    pts = forward_kinematics(dip_deg, pip_deg, mcp_deg, rig.finger).stacked()  # (5, 3) mm
    # Pinhole on the finger plane at distance_mm: u = cx + fx X / Z; the base sits at base_px.
    u = base_px[0] + cam.fx * pts[:, 0] / cam.distance_mm
    v = base_px[1] - cam.fy * pts[:, 2] / cam.distance_mm
    return np.stack([u, v], axis=1)


def render_frame(
    dip_deg: float,
    pip_deg: float,
    mcp_deg: float,
    *,
    rng: np.random.Generator | None = None,
    rig: RigConfig | None = None,
    base_px: tuple[float, float] = (470.0, 230.0),
    noise_sigma: float = 3.0,
    omit: tuple[str, ...] = (),
    colours: dict[str, tuple[int, int, int]] | None = None,
    extra: list[tuple[str, tuple[float, float], float]] | None = None,
    encode: bool = True,
) -> SyntheticFrame:
    """Render one 1280x720 frame of the finger at the given joint angles.

    Parameters
    ----------
    omit
        Markers not drawn (occluded).
    colours
        Override of marker BGR colours.
    extra
        Distractor discs ``(marker_colour_name | "bgr:B,G,R", (x, y), radius_px)``.
    """
    rig = rig or default_rig()
    rng = rng if rng is not None else np.random.default_rng(0)
    cam = rig.camera
    h, w = cam.height, cam.width
    centres = project_markers(dip_deg, pip_deg, mcp_deg, rig, base_px)
    # Grey background with a diagonal lighting gradient (multiplies everything drawn).
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    light = 0.75 + 0.35 * (xx / w) + 0.1 * (yy / h)  # (H, W)
    canvas = np.full((h, w, 3), 120, np.uint8)
    scale = 1 << SHIFT_BITS
    px_per_mm = cam.fx / cam.distance_mm
    # A light-grey printed finger body under the markers (low saturation, unlike the stickers).
    body = np.round(centres * scale).astype(np.int32)
    cv2.polylines(
        canvas, [body], False, (190, 190, 195), int(12 * px_per_mm), cv2.LINE_AA, SHIFT_BITS
    )
    spec = rig.markers
    for i, name in enumerate(MARKERS):
        if name in omit:
            continue
        bgr = (colours or {}).get(name, tuple(int(c) for c in getattr(spec, name).bgr))
        radius = getattr(spec, name).radius_mm * px_per_mm
        _disc(canvas, centres[i], radius, bgr)
    for colour, xy, radius in extra or []:
        if colour.startswith("bgr:"):
            bgr = tuple(int(c) for c in colour[4:].split(","))
        else:
            bgr = tuple(int(c) for c in getattr(spec, colour).bgr)
        _disc(canvas, np.asarray(xy, float), radius, bgr)
    img = canvas.astype(np.float32) * light[..., None]
    img += rng.normal(0.0, noise_sigma, img.shape).astype(np.float32)
    image = np.clip(img, 0, 255).astype(np.uint8)
    jpeg = b""
    if encode:
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, cam.jpeg_quality])
        assert ok
        jpeg = buf.tobytes()
    return SyntheticFrame(image, centres, (dip_deg, pip_deg, mcp_deg), jpeg)


def _disc(canvas: NDArray[np.uint8], xy: NDArray[np.float64], radius_px: float, bgr) -> None:
    scale = 1 << SHIFT_BITS
    centre = (round(float(xy[0]) * scale), round(float(xy[1]) * scale))
    cv2.circle(canvas, centre, round(radius_px * scale), bgr, -1, cv2.LINE_AA, SHIFT_BITS)


def random_postures(n: int, seed: int = 0, rig: RigConfig | None = None) -> NDArray[np.float64]:
    """``(n, 3)`` dip, pip, mcp angles drawn uniformly in the operating ranges."""
    rig = rig or default_rig()
    ops = rig.finger.operating_deg
    lo = np.array([ops.dip[0], ops.pip[0], ops.mcp[0]])
    hi = np.array([ops.dip[1], ops.pip[1], ops.mcp[1]])
    return np.random.default_rng(seed).uniform(lo, hi, (n, 3))
