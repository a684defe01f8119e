"""Colour markers -> joint angles: detection per frame, ROI tracking, flags, parallel batches.

Each frame is thresholded in HSV per marker (``configs/markers``), blobs are chosen by area and
circularity, and their sub-pixel centres give the link vectors whose signed angles are the joint
flexions. Frames never get silent guesses: a ``missing`` or ``ambiguous`` marker or an
``implausible`` angle makes ``label_ok`` False. The table and the angle convention:
docs/design.md §4; how markers are found: docs/pipeline.md (extract).
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from pipeline.extract.detection import (
    AMBIGUOUS,
    MISSING,
    OK,
    DetectorParams,
    MarkerDetection,
    compile_config,
    decode_jpeg,
    detect_markers,
)
from pipeline.files import dies_with_this_process
from rig.config import JOINTS, MARKERS, JointRangesDeg, default_rig

__all__ = [
    "AMBIGUOUS",
    "IMPLAUSIBLE",
    "MISSING",
    "FrameResult",
    "MarkerTracker",
    "angles_from_jpeg_frames",
    "compile_config",
    "detect_in_frame",
    "detect_in_jpeg",
    "hard_stops_array",
    "joint_angles_from_marker_array",
    "joint_angles_from_markers",
    "marker_centroids_from_frame",
    "one_opencv_thread",
    "results_to_frame",
]

IMPLAUSIBLE = "implausible"

Centroids = dict[str, tuple[float, float] | None]


# --------------------------------------------------------------------------------------------
# Angles


def joint_angles_from_marker_array(
    centroids_px: ArrayLike, flexion_sign: int = 1
) -> NDArray[np.float64]:
    """Joint flexion angles from marker centres, vectorised.

    Parameters
    ----------
    centroids_px
        ``(..., 5, 2)`` marker positions base, mcp, pip, dip, tip (x right, y down); NaN where
        a marker is missing.
    flexion_sign
        ``+1`` if a positive cross product (bending towards +y for a right-pointing finger) is
        flexion, ``-1`` for the mirrored view.

    Returns
    -------
    numpy.ndarray
        ``(..., 4)``: dip, pip, mcp, total in degrees; NaN where a needed marker is missing
        (total is NaN if any joint is).

    Examples
    --------
    >>> c = [[0, 0], [10, 0], [20, 0], [30, 0], [30, 10]]  # tip bent 90 deg down the image
    >>> joint_angles_from_marker_array(c).round(6).tolist()
    [90.0, 0.0, 0.0, 90.0]
    """
    c = np.asarray(centroids_px, dtype=np.float64)
    links = np.diff(c, axis=-2)  # (..., 4, 2): base->mcp, mcp->pip, pip->dip, dip->tip
    a, b = links[..., :-1, :], links[..., 1:, :]  # (..., 3, 2): link into / out of mcp, pip, dip
    dot = (a * b).sum(axis=-1)
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    mcp_pip_dip = np.degrees(np.arctan2(cross, dot)) * flexion_sign  # (..., 3)
    dip, pip, mcp = mcp_pip_dip[..., 2], mcp_pip_dip[..., 1], mcp_pip_dip[..., 0]
    return np.stack([dip, pip, mcp, dip + pip + mcp], axis=-1)


def joint_angles_from_markers(
    centroids: Mapping[str, tuple[float, float] | None], flexion_sign: int = 1
) -> tuple[float, float, float, float]:
    """``(dip, pip, mcp, total)`` in degrees from a ``{marker: (x, y) | None}`` mapping.

    NaN where a needed marker is missing; see :func:`joint_angles_from_marker_array`.
    """
    arr = np.array([centroids.get(m) or (np.nan, np.nan) for m in MARKERS], dtype=np.float64)
    dip, pip, mcp, total = joint_angles_from_marker_array(arr, flexion_sign)
    return float(dip), float(pip), float(mcp), float(total)


def hard_stops_array(hard_stops_deg: Any) -> NDArray[np.float64]:
    """Hard stops as ``(3, 2)`` rows dip, pip, mcp from a JointRangesDeg, mapping or array."""
    if hard_stops_deg is None:
        hard_stops_deg = default_rig().finger.hard_stops_deg
    if isinstance(hard_stops_deg, JointRangesDeg):
        return np.asarray(hard_stops_deg.as_array_like(), dtype=np.float64)
    if isinstance(hard_stops_deg, Mapping) or hasattr(hard_stops_deg, "dip"):
        get = hard_stops_deg.get if isinstance(hard_stops_deg, Mapping) else None
        rows = [get(j) if get else getattr(hard_stops_deg, j) for j in JOINTS]
        return np.asarray([list(r) for r in rows], dtype=np.float64)
    return np.asarray(hard_stops_deg, dtype=np.float64).reshape(3, 2)


# --------------------------------------------------------------------------------------------
# Per-frame results


@dataclass
class FrameResult:
    """Detections and angles of one frame.

    Attributes
    ----------
    centroids_px
        Full-resolution centre per marker; None when missing (ambiguous ones keep the best
        candidate, for display, but make the frame not ``label_ok``).
    areas_px
        Full-resolution blob area per marker (NaN when missing).
    flags
        ``"missing:<marker>"``, ``"ambiguous:<marker>"``, ``"implausible:<joint>"``.
    angles_deg
        ``(dip, pip, mcp, total)``, NaN where a marker is missing.
    label_ok
        No flag at all: every marker found once and every angle plausible.
    """

    centroids_px: Centroids
    areas_px: dict[str, float]
    flags: tuple[str, ...]
    angles_deg: tuple[float, float, float, float]
    label_ok: bool
    status: dict[str, str] = field(default_factory=dict)


def _result(
    dets: Mapping[str, MarkerDetection], params: DetectorParams, stops: NDArray[np.float64]
) -> FrameResult:
    flags = [f"{d.status}:{m}" for m, d in dets.items() if d.status != OK]
    centroids = {m: dets[m].xy_px for m in MARKERS}
    angles = joint_angles_from_markers(centroids, params.flexion_sign)
    margin = params.angle_margin_deg
    for j, (joint, angle) in enumerate(zip(JOINTS, angles[:3], strict=True)):
        if np.isfinite(angle) and not stops[j, 0] - margin <= angle <= stops[j, 1] + margin:
            flags.append(f"{IMPLAUSIBLE}:{joint}")
    return FrameResult(
        centroids_px=centroids,
        areas_px={m: dets[m].area_px for m in MARKERS},
        flags=tuple(flags),
        angles_deg=angles,
        label_ok=not flags,
        status={m: dets[m].status for m in MARKERS},
    )


class MarkerTracker:
    """Sequential detector that searches near each marker's last good position.

    After a marker is found unambiguously, the next frame thresholds only a window of
    ``roi_margin_px`` around it (cheap, and blind to distractors elsewhere); a marker not found
    there, or missing or ambiguous before, is searched in the whole frame.

    Parameters
    ----------
    cfg
        The ``markers`` config node (DictConfig, MarkersConfig or compiled params).
    hard_stops_deg
        Joint ranges for the implausible-angle flag (``rig.finger.hard_stops_deg``); default the
        repository's rig.
    """

    def __init__(self, cfg: Any, hard_stops_deg: Any = None) -> None:
        self.params = compile_config(cfg)
        self.stops_deg = hard_stops_array(hard_stops_deg)
        self.last_px: dict[str, tuple[float, float]] = {}

    def reset(self) -> None:
        """Forget every position: the next frame is searched in full."""
        self.last_px.clear()

    def update(self, image_bgr: NDArray[np.uint8], scale: int = 1) -> FrameResult:
        """Detect in one image at ``1/scale`` of the camera resolution and advance the track."""
        dets = detect_markers(image_bgr, self.params, scale, self.last_px)
        for name, det in dets.items():
            if det.status == OK and det.xy_px is not None:
                self.last_px[name] = det.xy_px
            else:
                self.last_px.pop(name, None)
        return _result(dets, self.params, self.stops_deg)


def detect_in_frame(
    image_bgr: NDArray[np.uint8], cfg: Any, hard_stops_deg: Any = None, scale: int = 1
) -> FrameResult:
    """Stateless detection in one decoded image (whole-frame search)."""
    params = compile_config(cfg)
    return _result(
        detect_markers(image_bgr, params, scale), params, hard_stops_array(hard_stops_deg)
    )


def marker_centroids_from_frame(image_bgr: NDArray[np.uint8], cfg: Any) -> Centroids:
    """Sub-pixel marker centres in a full-resolution BGR frame.

    Parameters
    ----------
    image_bgr
        ``(H, W, 3)`` uint8 frame.
    cfg
        The composed ``markers`` config node (DictConfig) or a :class:`MarkersConfig`.

    Returns
    -------
    dict
        ``{marker: (x_px, y_px)}`` for base, mcp, pip, dip, tip; None for a missing or
        ambiguous marker.
    """
    params = compile_config(cfg)
    dets = detect_markers(image_bgr, params, 1)
    return {m: (dets[m].xy_px if dets[m].status == OK else None) for m in MARKERS}


def detect_in_jpeg(
    jpeg_bytes: bytes,
    cfg: Any,
    tracker: MarkerTracker | None = None,
    scale: int | None = None,
    hard_stops_deg: Any = None,
) -> FrameResult:
    """Decode one JPEG frame at reduced resolution and detect the markers.

    Parameters
    ----------
    jpeg_bytes
        The camera's MJPG frame.
    cfg
        ``markers`` config; ignored when ``tracker`` is given (the tracker's is used).
    tracker
        Carries ROI state across frames; None for a stateless whole-frame search.
    scale
        Decode reduction 1, 2, 4 or 8; default ``markers.decode_scale``. Centres and areas are
        reported in full-resolution pixels whatever the scale.
    """
    if tracker is None:
        tracker = MarkerTracker(cfg, hard_stops_deg)
    scale = tracker.params.decode_scale if scale is None else scale
    return tracker.update(decode_jpeg(jpeg_bytes, scale), scale)


# --------------------------------------------------------------------------------------------
# Many frames: marker extraction of a whole recording in parallel chunks, and a table of results.
#
# ``pipeline.extract`` calls :func:`angles_from_jpeg_frames` on the camera frames of a session and
# :func:`results_to_frame` to get the columns of ``markers.parquet``.


def _process_chunk(
    jpegs: list[bytes], params: DetectorParams, stops: NDArray[np.float64]
) -> list[FrameResult]:
    tracker = MarkerTracker(params, stops)
    return [detect_in_jpeg(j, params, tracker) for j in jpegs]


@contextmanager
def one_opencv_thread() -> Iterator[None]:
    """OpenCV on one thread in this process, and in the workers it forks, for the block.

    The pool is the parallelism: OpenCV's own threads on ROI windows of a few thousand pixels
    cost more than they save, and the workers would compete with each other for the cores.
    Only in a process that multiprocessing did not start: a forked process must not
    reconfigure the thread pool it inherited without its threads (``cv2.setNumThreads`` there
    waits for them forever), so a stage run inside a pool worker (``make all`` extracts two
    sessions in two) keeps OpenCV's threads as they are; and set before this process forks its
    own workers, which then inherit the one thread (``make all`` enters it before it forks
    its two session workers).
    """
    if multiprocessing.parent_process() is not None:
        yield
        return
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def angles_from_jpeg_frames(
    frames: Iterable[bytes],
    cfg: Any,
    n_jobs: int = 1,
    chunk_size: int = 256,
    hard_stops_deg: Any = None,
    progress: bool = True,
    total: int | None = None,
    while_waiting: Callable[[], object] | None = None,
) -> list[FrameResult]:
    """Detect markers in many JPEG frames, in order, in parallel over contiguous chunks.

    ROI tracking is sequential, so each chunk of ``chunk_size`` frames gets its own tracker
    (the first frame of a chunk is searched in full); results therefore do not depend on
    ``n_jobs``. At most ``2 * n_jobs`` chunks are in flight, so ``frames`` may be a lazy reader.

    Parameters
    ----------
    frames
        JPEG bytes per frame, in time order.
    n_jobs
        Worker processes; 1 runs in this process.
    progress
        Show a tqdm bar (``total`` frames, if known).
    while_waiting
        Called once every frame has been handed out, before waiting for the workers' last
        chunks: the caller's remaining work (building a recording's tables) overlaps theirs.
    """
    from concurrent.futures import ProcessPoolExecutor
    from itertools import islice

    from pipeline.progress import progress_bar

    params = compile_config(cfg)
    stops = hard_stops_array(hard_stops_deg)
    it = iter(frames)
    chunks = iter(lambda: list(islice(it, chunk_size)), [])
    out: list[FrameResult] = []
    with (
        progress_bar(total=total, disable=not progress, unit="frame", desc="markers") as bar,
        one_opencv_thread(),
    ):
        if n_jobs <= 1:
            for chunk in chunks:
                out.extend(_process_chunk(chunk, params, stops))
                bar.update(len(chunk))
            if while_waiting is not None:
                while_waiting()
            return out
        # Workers die with this process even if it is SIGKILLed (pipeline.files).
        with ProcessPoolExecutor(max_workers=n_jobs, **dies_with_this_process()) as pool:
            pending = []
            for chunk in chunks:
                pending.append(pool.submit(_process_chunk, chunk, params, stops))
                while len(pending) >= 2 * n_jobs:
                    done = pending.pop(0).result()
                    out.extend(done)
                    bar.update(len(done))
            if while_waiting is not None:
                while_waiting()
            for fut in pending:
                done = fut.result()
                out.extend(done)
                bar.update(len(done))
    return out


def results_to_frame(results: Sequence[FrameResult]) -> pd.DataFrame:
    """One row per frame, units in the names.

    Columns: ``<marker>_x_px``, ``<marker>_y_px``, ``<marker>_area_px`` per marker (NaN when
    missing), ``theta_dip_deg``, ``theta_pip_deg``, ``theta_mcp_deg``, ``theta_total_deg``,
    ``label_ok`` and ``flags`` (``;``-joined, empty when none).
    """
    cols: dict[str, Any] = {}
    for m in MARKERS:
        xy = np.array([r.centroids_px[m] or (np.nan, np.nan) for r in results], np.float64)
        xy = xy.reshape(len(results), 2)  # (N, 2) also when N == 0
        cols[f"{m}_x_px"], cols[f"{m}_y_px"] = xy[:, 0], xy[:, 1]
        cols[f"{m}_area_px"] = np.array([r.areas_px[m] for r in results], np.float64)
    angles = np.array([r.angles_deg for r in results], np.float64).reshape(len(results), 4)
    for j, name in enumerate(("dip", "pip", "mcp", "total")):
        cols[f"theta_{name}_deg"] = angles[:, j]
    cols["label_ok"] = np.array([r.label_ok for r in results], bool)
    cols["flags"] = [";".join(r.flags) for r in results]
    return pd.DataFrame(cols)
