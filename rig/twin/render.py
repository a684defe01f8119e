"""Drawing and encoding the twin's colour frames (used by :mod:`rig.twin.camera`).

A pre-rendered background bank, the finger drawn only into the tiles it touches and spliced into
the cached JPEG (:class:`rig.twin.jpeg.TiledJpeg`). See docs/twin.md, "The camera and its
frames".
"""

from __future__ import annotations

import itertools
import math
from collections import OrderedDict
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.config import MARKERS
from rig.twin.jpeg import TiledJpeg

if TYPE_CHECKING:
    from rig.twin.world import World

_SHIFT = 4  # sub-pixel bits for cv2 drawing
_CACHE_SIZE = 32  # encoded frames kept for reuse (a dwell cycles through the noise bank)
_OCCLUDER_SCALE = 2.2  # occluder radius over the hidden marker's radius
_GLARE_BGR = (245, 245, 245)  # a marker washed out by glare
_OCCLUDER_BGR = (60, 60, 60)  # a dark cable or hand in front of a marker
_BLUR_MARGIN_PX = 40  # motion blur covers the finger's box grown by this much
_BANKS_KEPT = 2  # backgrounds kept per process (8 frames of 1280 x 720 each: some 24 MB)
#: Built backgrounds per (settings, noise stream state): light, frames, JPEGs, the state after.
_BANKS: OrderedDict[str, tuple[Any, ...]] = OrderedDict()


def project_points(points_mm: np.ndarray, world: World) -> np.ndarray:
    """Pixel positions ``(..., 2)`` of finger-frame points ``(..., 3)`` (pinhole + plumb bob)."""
    cam, s = world.cfg.camera, world.twin.camera
    z = cam.distance_mm
    x0 = (s.base_px[0] - cam.cx) * z / cam.fx
    y0 = (s.base_px[1] - cam.cy) * z / cam.fy
    xn = (points_mm[..., 0] + x0) / z
    yn = (-points_mm[..., 2] + y0) / z
    k1, k2, p1, p2, k3 = (list(cam.distortion) + [0.0] * 5)[:5]
    r2 = xn * xn + yn * yn
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2**3
    xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
    return np.stack([cam.fx * xd + cam.cx, cam.fy * yd + cam.cy], axis=-1)


class FrameRenderer:
    """Renders scenes (marker pixels + events) to JPEG bytes; OpenCV passed in by the camera."""

    def __init__(self, world: World, cv2: Any, rng: np.random.Generator) -> None:
        self._world = world
        self._cv2 = cv2
        self._rng = rng
        self._cache: OrderedDict[tuple[Any, ...], bytes] = OrderedDict()
        self.stats = {"rendered": 0, "cached": 0}
        cam = world.cfg.camera
        self.jpeg = TiledJpeg(
            cv2, cam.jpeg_quality, cam.width, cam.height,
            chroma_subsampling=world.twin.camera.chroma_subsampling,
        )  # fmt: skip
        key = repr((cam, world.twin.camera, rng.bit_generator.state))
        built = _BANKS.get(key)
        if built is None:
            self._build_bank()
            self._bank_jpeg = [self.jpeg.split(i) for i in self._bank] if self.jpeg.tiled else []
            for img in (self._light, *self._bank):
                img.flags.writeable = False  # shared by every renderer that reuses the bank
            built = (self._light, self._bank, self._bank_jpeg, rng.bit_generator.state)
            _BANKS[key] = built
            while len(_BANKS) > _BANKS_KEPT:
                _BANKS.popitem(last=False)
        else:
            _BANKS.move_to_end(key)
            self._light, self._bank, self._bank_jpeg, state = built
            rng.bit_generator.state = state  # as if the bank had been drawn again

    @property
    def bank_size(self) -> int:
        """Number of pre-rendered noisy backgrounds."""
        return len(self._bank)

    def _build_bank(self) -> None:
        c, s = self._world.cfg.camera, self._world.twin.camera
        yy, xx = np.mgrid[0 : c.height, 0 : c.width].astype(np.float32)
        r2 = ((xx - c.width / 2) ** 2 + (yy - c.height / 2) ** 2) / ((c.width / 2) ** 2 + 1.0)
        light = 1.0 + s.vignette_gain * r2 * 0.5 + s.vertical_gain * (yy / c.height - 0.5)
        base = light[..., None] * np.asarray(s.background_bgr, dtype=np.float32)
        self._light = light  # the markers and links are lit by the same lamp
        cv2 = self._cv2
        n = s.noise_bank_size if s.noise_enabled and s.noise_sigma > 0 else 1
        self._bank = []
        for _ in range(n):
            img = base
            if s.noise_enabled and s.noise_sigma > 0:
                noise = self._rng.standard_normal(base.shape, dtype=np.float32)
                img = cv2.scaleAdd(noise, float(s.noise_sigma), base)
            # Rounded and saturated to 0-255 (the floor at 0 keeps convertScaleAbs a plain cast).
            self._bank.append(cv2.convertScaleAbs(cv2.max(img, 0.0)))

    def encode(self, f: dict[str, Any]) -> bytes:
        """JPEG bytes of scene ``f`` (tiled, cached)."""
        key = (f["bank"], tuple(np.round(f["px"].ravel() * (1 << _SHIFT)).astype(int)))
        key = (*key, tuple(sorted(f["events"].items())))
        if f["events"].get("blur"):
            key = (*key, tuple(np.round(f["motion"], 1)))
        cached = self._cache.get(key)
        if cached is not None:
            self._cache.move_to_end(key)
            self.stats["cached"] += 1
            return cached
        jpeg = self.jpeg
        if jpeg.tiled:
            # Only the tiles the finger touches are drawn and encoded (see rig.twin.jpeg).
            lo, hi = self._dirty_box(f)
            box = jpeg.tile_box(lo, hi)
            patch = None
            if box is not None:
                r0, r1, c0, c1 = box
                y0, x0 = r0 * jpeg.mcu_h_px, c0 * jpeg.tile_px
                patch = self._bank[f["bank"]][y0 : r1 * jpeg.mcu_h_px, x0 : c1 * jpeg.tile_px]
                patch = patch.copy()
                self._draw(patch, f, np.array([x0, y0]))
            data = jpeg.splice(self._bank_jpeg[f["bank"]], patch, box)
        else:
            data = jpeg.encode(self.render_full(f))
        self._cache[key] = data
        if len(self._cache) > _CACHE_SIZE:
            self._cache.popitem(last=False)
        self.stats["rendered"] += 1
        return data

    def render_full(self, f: dict[str, Any]) -> np.ndarray:
        """The whole frame of scene ``f`` as a BGR image (the reference the tiles must equal)."""
        img = self._bank[f["bank"]].copy()
        self._draw(img, f, np.zeros(2, dtype=int))
        return img

    def _dirty_box(self, f: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """Pixel box ``(lo, hi)`` that drawing scene ``f`` can change."""
        w = self._world
        scale = w.cfg.camera.fx / w.cfg.camera.distance_mm
        r_max = max(getattr(w.cfg.markers, m).radius_mm for m in MARKERS) * scale
        margin = max(_OCCLUDER_SCALE * r_max, w.twin.camera.link_width_mm * scale) + 3.0
        lo, hi = f["px"].min(axis=0) - margin, f["px"].max(axis=0) + margin
        if f["events"].get("blur"):
            blo, bhi = self._blur_box(f)
            lo, hi = np.minimum(lo, blo), np.maximum(hi, bhi)
        return lo, hi

    def _draw(self, img: np.ndarray, f: dict[str, Any], origin: np.ndarray) -> None:
        """Links, markers, occluder and blur of scene ``f``; ``img`` starts at ``origin`` px."""
        cv2, w = self._cv2, self._world
        s, cam = w.twin.camera, w.cfg.camera
        scale = cam.fx / cam.distance_mm
        pts = np.round((f["px"] - origin) * (1 << _SHIFT)).astype(np.int64)
        link_px = max(1, round(s.link_width_mm * scale))
        # The finger is lit as the background is where it stands (one factor for the whole finger).
        mid = np.clip(np.mean(f["px"], axis=0), 0, [cam.width - 1, cam.height - 1]).astype(int)
        lit = float(self._light[mid[1], mid[0]])
        link = tuple(min(255, round(c * lit)) for c in s.link_bgr)
        for a, b in itertools.pairwise(pts):
            a_pt, b_pt = (int(a[0]), int(a[1])), (int(b[0]), int(b[1]))
            cv2.line(img, a_pt, b_pt, link, link_px, cv2.LINE_AA, _SHIFT)
        occluded = f["events"].get("occluded")
        for i, name in enumerate(MARKERS):
            spec = getattr(w.cfg.markers, name)
            u, v = np.clip(f["px"][i], 0, [cam.width - 1, cam.height - 1]).astype(int)
            colour = tuple(min(255, round(c * float(self._light[v, u]))) for c in spec.bgr)
            if occluded == i and f["events"].get("glare"):
                colour = _GLARE_BGR
            r = round(spec.radius_mm * scale * (1 << _SHIFT))
            cv2.circle(img, (int(pts[i, 0]), int(pts[i, 1])), r, colour, -1, cv2.LINE_AA, _SHIFT)
        if occluded is not None and not f["events"].get("glare"):
            spec = getattr(w.cfg.markers, MARKERS[occluded])
            r = round(_OCCLUDER_SCALE * spec.radius_mm * scale * (1 << _SHIFT))
            p = pts[occluded]
            cv2.circle(img, (int(p[0]), int(p[1])), r, _OCCLUDER_BGR, -1, cv2.LINE_AA, _SHIFT)
        if f["events"].get("blur"):
            self._blur(img, f, origin)

    def _blur_box(self, f: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        cam = self._world.cfg.camera
        top = [cam.width - 1, cam.height - 1]
        lo = np.clip(f["px"].min(axis=0) - _BLUR_MARGIN_PX, 0, top).astype(int)
        hi = np.clip(f["px"].max(axis=0) + _BLUR_MARGIN_PX, 0, top).astype(int)
        return lo, hi

    def _blur(self, img: np.ndarray, f: dict[str, Any], origin: np.ndarray) -> None:
        """Linear motion blur over the finger's bounding box, along the tip's motion."""
        cv2, s = self._cv2, self._world.twin.camera
        n = s.blur_length_px
        m = f["motion"]
        ang = math.atan2(m[1], m[0]) if np.hypot(*m) > 0.5 else 0.0
        kernel = np.zeros((n, n), np.float32)
        c = (n - 1) / 2
        cv2.line(kernel, (round(c - c * math.cos(ang)), round(c - c * math.sin(ang))),
                 (round(c + c * math.cos(ang)), round(c + c * math.sin(ang))), 1.0, 1)  # fmt: skip
        kernel /= max(kernel.sum(), 1.0)
        lo, hi = self._blur_box(f)
        lo, hi = lo - origin.astype(int), hi - origin.astype(int)
        if (hi > lo).all():
            roi = img[lo[1] : hi[1], lo[0] : hi[0]]
            roi[:] = cv2.filter2D(roi, -1, kernel)
