"""The Kinect colour camera of the twin: markers rendered through the pinhole model, MJPG frames.

Each marker is drawn centred exactly on its point, so consecutive link angles are MCP, PIP and
DIP; OpenCV is imported in :meth:`TwinCamera.start`, frames are rendered (:mod:`rig.twin.render`)
only when read. See docs/twin.md, "The camera and its frames".
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.config import MARKERS
from rig.interfaces import CameraCalibration, ColorFrame
from rig.twin.clocks import DeviceClock
from rig.twin.render import FrameRenderer, project_points

if TYPE_CHECKING:
    from rig.twin.world import World

_EXIT_MARGIN_PX = 20.0  # a bumped camera puts the DIP marker this far past the right edge


class TwinCamera:
    """:class:`rig.interfaces.Camera` of the twin."""

    def __init__(self, world: World) -> None:
        self._world = world
        self._rng = world.rng["camera"]
        self._queue: deque[dict[str, Any]] = deque()
        self.renderer: FrameRenderer | None = None
        self._index = 0
        self._prev_px: np.ndarray | None = None
        self._cv2: Any = None
        self.next_exposure_ns = 0
        self._last_host_ns = 0
        self.clock: DeviceClock | None = None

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
        self.clock = DeviceClock(
            0.0, w.camera_drift_ppm, 1e6, now, wrap=w.cfg.camera.clock_wrap_us or None
        )
        self._period_ns = 1e9 / w.cfg.camera.fps / self.clock.rate
        self._first_ns = now + round(w.camera_offset_us * 1e3 / self.clock.rate)
        self.next_exposure_ns = self._first_ns
        # The camera's clock mapping for the ground truth (it restarts at every start).
        w.truth_records.append(
            {"source": "camera_start", "t_ns": now, "camera_clock": self.clock.mapping()}
        )
        self.renderer = FrameRenderer(w, cv2, self._rng)
        w.camera_hook = self

    # ----------------------------------------------------------------------------------------
    def on_exposure(self, t_ns: int, theta_rad: np.ndarray) -> None:
        """Called by the world at each exposure: fix the scene and its random events now."""
        w, s, cam = self._world, self._world.twin.camera, self._world.cfg.camera
        deg = np.degrees(theta_rad)
        # Marker points = joints and tip (rig.kinematics.forward_kinematics, closed form).
        px = project_points(w.statics.points_mm(theta_rad), w)
        rng = self._rng
        u = rng.random(4)
        bank_i = int(rng.integers(self.renderer.bank_size))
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
        host_ns = w.camera_latency.receive_ns(t_ns + round(cam.exposure_to_host_ms * 1e6))
        # Dropped or late (drawn only when switched on: the default stream is unchanged).
        dropped = late_ns = 0
        if s.drop_probability > 0 or s.late_probability > 0:
            fr = w.rng["camera_faults"]
            u_drop, u_late, u_ms = fr.random(3)
            dropped = bool(u_drop < s.drop_probability)
            if not dropped and u_late < s.late_probability:
                lo, hi = s.late_ms
                late_ns = round((lo + (hi - lo) * u_ms) * 1e6)
        # Delivery stays in order: a frame waits behind a late one still in the pipe.
        host_ns = max(host_ns + late_ns, self._last_host_ns)
        if late_ns:
            events["late_ms"] = late_ns / 1e6
        if dropped:
            events["dropped"] = True
        else:
            self._last_host_ns = host_ns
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
        if not dropped:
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
            f["index"], f["device_time_us"], f["host_time_ns"], "jpeg", self.renderer.encode(f),
            cam.width, cam.height,
        )  # fmt: skip

    @property
    def stats(self) -> dict[str, int]:
        """Frames ``rendered`` and ``cached`` (reused bytes) so far."""
        return dict(self.renderer.stats) if self.renderer else {"rendered": 0, "cached": 0}

    def stop(self) -> None:
        """Stop streaming; pending frames are dropped."""
        self._world.camera_hook = None
        self._queue.clear()
        self._cv2 = None
