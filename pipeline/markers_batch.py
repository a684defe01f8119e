"""Many frames: marker extraction of a whole recording in parallel chunks, and a table of results.

``pipeline.extract`` calls :func:`angles_from_jpeg_frames` on the camera frames of a session and
:func:`results_to_frame` to get the columns of ``markers.parquet``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from pipeline.marker_detection import DetectorParams, compile_config
from pipeline.markers import FrameResult, MarkerTracker, detect_in_jpeg, hard_stops_array
from rig.config import MARKERS

__all__ = ["angles_from_jpeg_frames", "results_to_frame"]


def _process_chunk(
    jpegs: list[bytes], params: DetectorParams, stops: NDArray[np.float64]
) -> list[FrameResult]:
    tracker = MarkerTracker(params, stops)
    return [detect_in_jpeg(j, params, tracker) for j in jpegs]


def angles_from_jpeg_frames(
    frames: Iterable[bytes],
    cfg: Any,
    n_jobs: int = 1,
    chunk_size: int = 256,
    hard_stops_deg: Any = None,
    progress: bool = True,
    total: int | None = None,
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
    """
    from concurrent.futures import ProcessPoolExecutor
    from itertools import islice

    from pipeline.progress import progress_bar
    from pipeline.workers import dies_with_this_process

    params = compile_config(cfg)
    stops = hard_stops_array(hard_stops_deg)
    it = iter(frames)
    chunks = iter(lambda: list(islice(it, chunk_size)), [])
    out: list[FrameResult] = []
    with progress_bar(total=total, disable=not progress, unit="frame", desc="markers") as bar:
        if n_jobs <= 1:
            for chunk in chunks:
                out.extend(_process_chunk(chunk, params, stops))
                bar.update(len(chunk))
            return out
        # Workers die with this process even if it is SIGKILLed (pipeline.workers).
        with ProcessPoolExecutor(max_workers=n_jobs, **dies_with_this_process()) as pool:
            pending = []
            for chunk in chunks:
                pending.append(pool.submit(_process_chunk, chunk, params, stops))
                while len(pending) >= 2 * n_jobs:
                    done = pending.pop(0).result()
                    out.extend(done)
                    bar.update(len(done))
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
