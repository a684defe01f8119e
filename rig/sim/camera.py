"""The Kinect colour camera of the twin: markers rendered through the pinhole model, MJPG frames.

The finger lies in a plane ``camera.distance_mm`` in front of the camera, its base projected at
``sim.camera.base_px``; finger +x maps to image right and finger -z (the palm, where flexion
moves the tip) to image down. **Each marker is drawn centred exactly on its point**: ``base`` on
the base joint, ``mcp``/``pip``/``dip`` on those joint axes, ``tip`` on the fingertip, so the link
vectors base->mcp, mcp->pip, pip->dip, dip->tip are the metacarpal, proximal, middle and distal
links and consecutive angles between them are MCP, PIP and DIP.

OpenCV is imported lazily in :meth:`SimCamera.start`, like a vendor SDK. Speed: the lit, noisy
background is pre-rendered into a small bank once; each frame copies one, draws the links and
markers (anti-aliased, 4 bits of sub-pixel precision) and JPEG-encodes it; identical frames (a
dwell, same noise pattern) reuse their encoded bytes.
"""

from __future__ import annotations

import itertools
import math
from collections import OrderedDict, deque
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.config import MARKERS
from rig.interfaces import CameraCalibration, ColorFrame
from rig.sim.clocks import DeviceClock
from rig.sim.jpeg import MCU_PX, TiledJpeg

if TYPE_CHECKING:
    from rig.sim.world import World

_SHIFT = 4  # sub-pixel bits for cv2 drawing
_CACHE_SIZE = 32  # encoded frames kept for reuse (a dwell cycles through the noise bank)
_EXIT_MARGIN_PX = 20.0  # a bumped camera puts the DIP marker this far past the right edge
_OCCLUDER_SCALE = 2.2  # occluder radius over the hidden marker's radius
_GLARE_BGR = (245, 245, 245)  # a marker washed out by glare
_OCCLUDER_BGR = (60, 60, 60)  # a dark cable or hand in front of a marker
_BLUR_MARGIN_PX = 40  # motion blur covers the finger's box grown by this much


def project_points(points_mm: np.ndarray, world: World) -> np.ndarray:
    """Pixel positions ``(..., 2)`` of finger-frame points ``(..., 3)`` (pinhole + plumb bob)."""
    cam, s = world.cfg.camera, world.sim.camera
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


class SimCamera:
    """:class:`rig.interfaces.Camera` of the twin."""

    def __init__(self, world: World) -> None:
        self._world = world
        self._rng = world.rng["camera"]
        self._queue: deque[dict[str, Any]] = deque()
        self._bank: list[np.ndarray] = []
        self._cache: OrderedDict[tuple[Any, ...], bytes] = OrderedDict()
        self._index = 0
        self._prev_px: np.ndarray | None = None
        self._cv2: Any = None
        self.next_exposure_ns = 0
        self.clock: DeviceClock | None = None
        self.stats = {"rendered": 0, "cached": 0}

    # ----------------------------------------------------------------------------------------
    def calibration(self) -> CameraCalibration:
        """Intrinsics from ``rig.camera`` (the twin renders through exactly these)."""
        c = self._world.cfg.camera
        k = (c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0)
        return CameraCalibration(c.width, c.height, k, tuple(float(v) for v in c.distortion))

    def start(self) -> None:
        """Build the background bank; the device clock restarts here; frames follow at ``fps``."""
        import cv2  # lazy: rig/ imports with numpy alone

        self._cv2 = cv2
        w = self._world
        w.advance_to_now()
        now = w.clock.now_ns()
        self.clock = DeviceClock(0.0, w.camera_drift_ppm, 1e6, now)
        self._period_ns = 1e9 / w.cfg.camera.fps / self.clock.rate
        self._first_ns = now + round(w.camera_offset_us * 1e3 / self.clock.rate)
        self.next_exposure_ns = self._first_ns
        # The camera's clock mapping for the ground truth (it restarts at every start).
        w.truth_records.append(
            {"source": "camera_start", "t_ns": now, "camera_clock": self.clock.mapping()}
        )
        self._build_bank()
        self._jpeg = TiledJpeg(
            cv2, w.cfg.camera.jpeg_quality, w.cfg.camera.width, w.cfg.camera.height
        )
        self._bank_jpeg = [self._jpeg.split(img) for img in self._bank] if self._jpeg.tiled else []
        w.camera_hook = self

    def _build_bank(self) -> None:
        c, s = self._world.cfg.camera, self._world.sim.camera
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

    # ----------------------------------------------------------------------------------------
    def on_exposure(self, t_ns: int, theta_rad: np.ndarray) -> None:
        """Called by the world at each exposure: fix the scene and its random events now."""
        w, s, cam = self._world, self._world.sim.camera, self._world.cfg.camera
        deg = np.degrees(theta_rad)
        # Marker points = joints and tip (rig.kinematics.forward_kinematics, closed form).
        px = project_points(w.statics.points_mm(theta_rad), w)
        rng = self._rng
        u = rng.random(4)
        bank_i = int(rng.integers(len(self._bank)))
        events: dict[str, Any] = {"blur": bool(u[0] < s.blur_probability)}
        if u[1] < s.occlusion_probability:
            events["occluded"] = int(rng.integers(len(MARKERS)))
            events["glare"] = bool(rng.random() < 0.5)
        if u[2] < s.exit_probability:
            # The camera is bumped right: the tip side of the finger leaves the frame.
            px = px + np.array([cam.width - px[3, 0] + _EXIT_MARGIN_PX, 0.0])
            events["exit"] = True
        motion = px[-1] - (self._prev_px[-1] if self._prev_px is not None else px[-1])
        self._prev_px = px
        r_px = np.array([getattr(w.cfg.markers, m).radius_mm for m in MARKERS]) * cam.fx
        r_px = r_px / cam.distance_mm
        inside = (
            (px[:, 0] - r_px >= 0)
            & (px[:, 0] + r_px < cam.width)
            & (px[:, 1] - r_px >= 0)
            & (px[:, 1] + r_px < cam.height)
        )
        visible = inside.copy()
        if "occluded" in events:
            visible[events["occluded"]] = False
        assert self.clock is not None
        dev_us = self.clock.read(t_ns)
        host_ns = w.camera_latency.receive_ns(t_ns + round(s.latency_ms * 1e6))
        frame = {
            "index": self._index,
            "t_ns": t_ns,
            "device_time_us": dev_us,
            "host_time_ns": host_ns,
            "px": px,
            "motion": motion,
            "bank": bank_i,
            "events": events,
        }
        self._queue.append(frame)
        w.truth_records.append(
            {
                "source": "frame",
                "t_ns": t_ns,
                "frame_index": self._index,
                "device_time_us": dev_us,
                "host_time_ns": host_ns,
                "theta_dip_deg": float(deg[0]),
                "theta_pip_deg": float(deg[1]),
                "theta_mcp_deg": float(deg[2]),
                "theta_total_deg": float(deg.sum()),
                "markers_px": {
                    m: [float(px[i, 0]), float(px[i, 1])] for i, m in enumerate(MARKERS)
                },
                "markers_visible": {m: bool(visible[i]) for i, m in enumerate(MARKERS)},
                "events": dict(events),
            }
        )
        self._index += 1
        self.next_exposure_ns = self._first_ns + round(self._index * self._period_ns)

    # ----------------------------------------------------------------------------------------
    def read(self, timeout_s: float = 1.0) -> ColorFrame | None:
        """Next frame received by now, in order, or ``None``; never advances the clock."""
        w = self._world
        if self._cv2 is None:
            return None
        w.advance_to_now()
        if not self._queue or self._queue[0]["host_time_ns"] > w.clock.now_ns():
            return None
        f = self._queue.popleft()
        #: The scene of the frame just returned (tests re-render it in full).
        self.last_scene = f
        cam = w.cfg.camera
        return ColorFrame(
            f["index"], f["device_time_us"], f["host_time_ns"], "jpeg", self._encode(f),
            cam.width, cam.height,
        )  # fmt: skip

    def _encode(self, f: dict[str, Any]) -> bytes:
        key = (f["bank"], tuple(np.round(f["px"].ravel() * (1 << _SHIFT)).astype(int)))
        key = (*key, tuple(sorted(f["events"].items())))
        if f["events"].get("blur"):
            key = (*key, tuple(np.round(f["motion"], 1)))
        cached = self._cache.get(key)
        if cached is not None:
            self._cache.move_to_end(key)
            self.stats["cached"] += 1
            return cached
        jpeg = self._jpeg
        if jpeg.tiled:
            # Only the tiles the finger touches are drawn and encoded (see rig.sim.jpeg).
            lo, hi = self._dirty_box(f)
            box = jpeg.tile_box(lo, hi)
            patch = None
            if box is not None:
                r0, r1, c0, c1 = box
                y0, x0 = r0 * MCU_PX, c0 * jpeg.tile_px
                patch = self._bank[f["bank"]][y0 : r1 * MCU_PX, x0 : c1 * jpeg.tile_px].copy()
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
        margin = max(_OCCLUDER_SCALE * r_max, w.sim.camera.link_width_mm * scale) + 3.0
        lo, hi = f["px"].min(axis=0) - margin, f["px"].max(axis=0) + margin
        if f["events"].get("blur"):
            blo, bhi = self._blur_box(f)
            lo, hi = np.minimum(lo, blo), np.maximum(hi, bhi)
        return lo, hi

    def _draw(self, img: np.ndarray, f: dict[str, Any], origin: np.ndarray) -> None:
        """Links, markers, occluder and blur of scene ``f``; ``img`` starts at ``origin`` px."""
        cv2, w = self._cv2, self._world
        s, cam = w.sim.camera, w.cfg.camera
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
        cv2, s = self._cv2, self._world.sim.camera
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

    def stop(self) -> None:
        """Stop streaming; pending frames are dropped."""
        self._world.camera_hook = None
        self._queue.clear()
        self._cv2 = None
