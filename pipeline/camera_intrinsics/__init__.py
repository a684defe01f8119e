"""``make camera-intrinsics``: a UVC camera's intrinsics from views of a printed pattern.

Views of a chessboard or a ChArUco board, grabbed from ``rig.hardware.uvc``'s camera while the
board moves (or read from a folder of JPEG frames or a video), fitted with OpenCV's pinhole
model and plumb-bob distortion, written whole under a lock to ``rig.hardware.uvc.intrinsics_path``
(kept unless ``overwrite=true``), where the camera reads them at every capture's start.
See docs/hardware.md (camera intrinsics).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TypedDict

import cv2
import numpy as np
from numpy.typing import NDArray
from omegaconf import DictConfig

from pipeline.config import CameraIntrinsicsConfig, Config, validate_config
from pipeline.files import atomic_write, exclusive_lock
from rig.config import CameraConfig, UvcConfig
from rig.hardware.uvc import UvcCamera
from rig.interfaces import ColorFrame, DeviceError

#: OpenCV's corner finder with its quick rejection of frames without the board (a live camera
#: sees many while the board moves), then sub-pixel corners as OpenCV's calibration sample does.
CHESSBOARD_FLAGS = (
    cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
)
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)


class CameraIntrinsicsSummary(TypedDict):
    """The fit written: where, from how many views, and how well it reprojects."""

    path: str
    source: str
    pattern: str
    views: int
    frames_read: int
    rms_px: float
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: list[float]


@dataclass
class View:
    """One view with the pattern found: board points (mm) and their image points (px)."""

    object_mm: NDArray[np.float32]  # (N, 3)
    image_px: NDArray[np.float32]  # (N, 2)


class IntrinsicsBusy(RuntimeError):
    """Another process is writing the same intrinsics file."""


def _out_path(typed: Config) -> Path:
    hw = typed.rig.hardware
    if hw is None or hw.uvc is None:
        raise ValueError(
            "camera-intrinsics: needs rig=hardware (it writes rig.hardware.uvc.intrinsics_path)"
        )
    return Path(hw.uvc.intrinsics_path)


def needs_run(cfg: DictConfig | Config) -> bool:
    """Whether the intrinsics file is missing (an existing one is replaced only on request)."""
    typed = validate_config(cfg)
    return typed.overwrite or not _out_path(typed).exists()


class PatternFinder:
    """Finds the configured pattern in a grey image: its board points and image points."""

    def __init__(self, cc: CameraIntrinsicsConfig) -> None:
        if len(cc.pattern_size) != 2 or min(cc.pattern_size) < 2:
            raise ValueError(
                f"camera_intrinsics.pattern_size: two counts >= 2, got {list(cc.pattern_size)}"
            )
        self.cc = cc
        cols, rows = (int(v) for v in cc.pattern_size)
        if cc.pattern == "chessboard":
            grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float32)
            self._board_mm = np.hstack([grid * cc.square_mm, np.zeros((len(grid), 1), np.float32)])
            self._size = (cols, rows)
            return
        if cc.marker_mm >= cc.square_mm:
            raise ValueError(
                f"camera_intrinsics.marker_mm: {cc.marker_mm} must be smaller than square_mm "
                f"{cc.square_mm}"
            )
        if not hasattr(cv2.aruco, cc.aruco_dictionary):
            raise ValueError(
                f"camera_intrinsics.aruco_dictionary: {cc.aruco_dictionary!r} is not an OpenCV "
                "ArUco dictionary (DICT_4X4_50, DICT_5X5_100, ...)"
            )
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, cc.aruco_dictionary))
        self._board = cv2.aruco.CharucoBoard((cols, rows), cc.square_mm, cc.marker_mm, dictionary)
        self._detector = cv2.aruco.CharucoDetector(self._board)

    def find(self, gray: NDArray[np.uint8]) -> View | None:
        if self.cc.pattern == "chessboard":
            found, corners = cv2.findChessboardCorners(gray, self._size, flags=CHESSBOARD_FLAGS)
            if not found:
                return None
            corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), SUBPIX_CRITERIA)
            return View(self._board_mm, corners.reshape(-1, 2).astype(np.float32))
        corners, ids, _, _ = self._detector.detectBoard(gray)
        if ids is None or len(ids) < 6:  # fewer corners than a homography's worth of margin
            return None
        obj, img = self._board.matchImagePoints(corners, ids)
        return View(obj.reshape(-1, 3).astype(np.float32), img.reshape(-1, 2).astype(np.float32))


def _gray(jpeg: bytes, where: str) -> NDArray[np.uint8]:
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ValueError(f"{where}: not a JPEG image")
    return image


def _views_from_folder(
    folder: Path, finder: PatternFinder, camera: CameraConfig
) -> tuple[list[View], int]:
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".jpg", ".jpeg"))
    if not files:
        raise ValueError(f"camera_intrinsics.source: {folder} holds no .jpg frames")
    views = []
    for path in files:
        gray = _gray(path.read_bytes(), str(path))
        if gray.shape != (camera.height, camera.width):
            raise ValueError(
                f"{path}: {gray.shape[1]}x{gray.shape[0]}, the camera gives "
                f"{camera.width}x{camera.height}"
            )
        if (view := finder.find(gray)) is not None:
            views.append(view)
    return views, len(files)


def _views_from_camera(
    camera: UvcCamera, finder: PatternFinder, cc: CameraIntrinsicsConfig, live: bool
) -> tuple[list[View], int]:
    """Views from a camera: from a live one the newest frame every ``grab_interval_s`` (the
    board moves in between), from a video file every frame."""
    views: list[View] = []
    read = 0
    t_end = time.monotonic() + cc.max_wait_s
    next_grab = time.monotonic()
    camera.start()
    try:
        while len(views) < cc.views and time.monotonic() < t_end:
            try:
                frame: ColorFrame | None = camera.read(timeout_s=0.5)
            except DeviceError:
                if live:
                    raise
                break  # the end of the video
            if frame is None:
                continue
            read += 1
            if live and time.monotonic() < next_grab:
                continue
            next_grab = time.monotonic() + cc.grab_interval_s
            if (view := finder.find(_gray(frame.data, f"frame {frame.index}"))) is not None:
                views.append(view)
    finally:
        camera.stop()
    return views, read


def fit_intrinsics(
    views: list[View], width: int, height: int
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """``cv2.calibrateCamera`` on the views: RMS reprojection error (px), K (3x3), D (5)."""
    rms, k, d, _, _ = cv2.calibrateCamera(
        [v.object_mm for v in views], [v.image_px for v in views], (width, height), None, None
    )
    return float(rms), np.asarray(k, np.float64), np.asarray(d, np.float64).reshape(-1)[:5]


def run(cfg: DictConfig | Config) -> CameraIntrinsicsSummary:
    """Grab or read the views, fit, check and write the intrinsics; return the summary."""
    typed = validate_config(cfg)
    out = _out_path(typed)
    cc = typed.camera_intrinsics
    cam = typed.rig.camera
    uvc = typed.rig.hardware.uvc if typed.rig.hardware is not None else None
    assert uvc is not None  # _out_path checked it
    if out.exists() and not typed.overwrite:
        raise FileExistsError(f"{out}: intrinsics exist; pass overwrite=true to replace them")
    finder = PatternFinder(cc)

    def refuse(holder: str) -> IntrinsicsBusy:
        return IntrinsicsBusy(f"{out}: being written by another process (pid {holder})")

    with exclusive_lock(out.with_name(out.name + ".lock"), refuse):
        source = Path(cc.source)
        if cc.source == "camera":
            camera = UvcCamera(cam, uvc, need_intrinsics=False)
            views, read = _views_from_camera(camera, finder, cc, live=True)
        elif source.is_dir():
            views, read = _views_from_folder(source, finder, cam)
        elif source.is_file():
            as_file = UvcConfig(device=str(source), frame_timeout_s=uvc.frame_timeout_s)
            no_controls = dataclasses.replace(cam, controls=None)  # a file has none to set
            camera = UvcCamera(no_controls, as_file, backend="ffmpeg", need_intrinsics=False)
            views, read = _views_from_camera(camera, finder, cc, live=False)
        else:
            raise ValueError(
                f"camera_intrinsics.source: {cc.source!r} is neither 'camera' nor a folder or "
                "video file"
            )
        if len(views) < 3:
            raise ValueError(
                f"camera_intrinsics: the {cc.pattern} {list(cc.pattern_size)} was found in "
                f"{len(views)} of {read} frames from {cc.source}, the fit needs at least 3 "
                f"(asked for {cc.views}); check pattern_size against the print"
            )
        rms, k, d = fit_intrinsics(views, cam.width, cam.height)
        if rms > cc.max_rms_px:
            raise ValueError(
                f"camera_intrinsics: reprojection error {rms:.3f} px over {len(views)} views is "
                f"above camera_intrinsics.max_rms_px {cc.max_rms_px}; check square_mm and that "
                "the print is flat"
            )
        doc = {
            "width": cam.width,
            "height": cam.height,
            "K": [float(v) for v in k.reshape(-1)],
            "D": [float(v) for v in d],
            "distortion_model": "plumb_bob",
            "rms_px": rms,
            "views": len(views),
            "pattern": {
                "kind": cc.pattern,
                "size": list(cc.pattern_size),
                "square_mm": cc.square_mm,
            },
            "source": cc.source,
            "written_wall_time_ns": time.time_ns(),
        }
        atomic_write(out, lambda tmp: tmp.write_text(json.dumps(doc, indent=1) + "\n"))
    return CameraIntrinsicsSummary(
        path=str(out),
        source=cc.source,
        pattern=cc.pattern,
        views=len(views),
        frames_read=read,
        rms_px=round(rms, 4),
        fx_px=float(k[0, 0]),
        fy_px=float(k[1, 1]),
        cx_px=float(k[0, 2]),
        cy_px=float(k[1, 2]),
        distortion=[float(v) for v in d],
    )


def format_summary(summary: CameraIntrinsicsSummary) -> str:
    """Two lines: the file and the fit."""
    return (
        f"camera intrinsics -> {summary['path']} ({summary['views']} views of "
        f"{summary['frames_read']} frames, {summary['pattern']})\n"
        f"  fx {summary['fx_px']:.1f} px, fy {summary['fy_px']:.1f} px, cx {summary['cx_px']:.1f} "
        f"px, cy {summary['cy_px']:.1f} px, reprojection RMS {summary['rms_px']:.3f} px"
    )
