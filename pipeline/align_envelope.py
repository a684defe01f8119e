"""Device counters unwrapped, the lower envelope of (device, host receive) pairs, and the naive
mean fit it replaces.

Receive latency is one-sided, so the host receive time of a sample is its instant plus a
non-negative delay: the minima of ``host - slope * device`` over short windows trace the
instants (plus the smallest delay), and a line through them is the clock mapping. Pure numpy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from pipeline.align_clocks import ClockFitParams

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def unwrap_and_split(
    device: ArrayLike,
    host_ns: ArrayLike,
    units_per_s: float,
    wrap: int | None = None,
    reset_tolerance_s: float = 0.02,
    max_drift_ppm: float = 20000.0,
) -> tuple[FloatArray, IntArray, int]:
    """Unwrapped device time (s) and the candidate breaks: steps that disagree with the host.

    A candidate is a step whose device advance differs from the host's by more than
    ``reset_tolerance_s`` (plus ``max_drift_ppm`` of the step): a device reset, or a burst of
    late receptions (the host stalled). :func:`fit_clock` tells them apart.

    Returns
    -------
    device_s
        Device time in seconds, unwrapped (continuous across candidates, so a false candidate
        costs nothing).
    starts
        Index of the first sample after each candidate, with ``0`` first.
    wraps
        Number of counter wraps unwrapped (at steps that are not candidates).
    """
    d = np.asarray(device, dtype=np.int64)
    h = np.asarray(host_ns, dtype=np.int64)
    if d.size == 0:
        return np.zeros(0), np.zeros(1, np.int64), 0
    step = np.diff(d).astype(np.float64)
    host_step = np.diff(h).astype(np.float64) * 1e-9 * units_per_s  # in device units
    n_wrap = np.zeros_like(step)
    if wrap:
        n_wrap = np.round((host_step - step) / wrap)
        step = step + n_wrap * wrap
    tol = (reset_tolerance_s + max_drift_ppm * 1e-6 * np.abs(host_step / units_per_s)) * units_per_s
    jump = np.abs(step - host_step) > tol
    wraps = int(np.count_nonzero(n_wrap[~jump]))
    device_s = (d[0] + np.concatenate([[0.0], np.cumsum(step)])) / units_per_s
    starts = np.concatenate([[0], np.flatnonzero(jump) + 1]).astype(np.int64)
    return device_s, starts, wraps


def window_minima(x: FloatArray, z: FloatArray, window_s: float) -> tuple[FloatArray, FloatArray]:
    """Per window of ``x`` (sorted): the smallest ``z`` and the mean ``x`` of the samples at it.

    The mean, not the first: a counter of whole milliseconds ties many samples at the minimum,
    and taking the first of each window would tilt the fitted drift.
    """
    span = float(x[-1] - x[0])
    # Enough samples per window to catch a low-latency one: short segments get wider windows.
    # At least four windows where there are samples for them, so a short span still has a slope.
    n_win = max(1, min(max(int(span // window_s), 4), x.size // 5))
    # x is sorted, so windows are contiguous runs: reduceat does each in one pass.
    edges = np.unique(np.searchsorted(x, x[0] + np.arange(n_win) * (span / n_win), side="left"))
    sizes = np.diff(np.append(edges, x.size))
    z_min = np.minimum.reduceat(z, edges)
    at_min = z <= np.repeat(z_min, sizes) + 1e-9
    count = np.add.reduceat(at_min.astype(np.float64), edges)
    wx = np.add.reduceat(np.where(at_min, x, 0.0), edges) / count
    return wx, z_min


def fit_envelope(
    x: FloatArray, y: FloatArray, p: ClockFitParams, slope: float | None = None
) -> tuple[float, float, int]:
    """Lower-envelope line ``y = a + b x`` of one stretch of samples.

    Parameters
    ----------
    x, y
        Device and host times in s from the stretch's first sample, ``x`` ascending.
    params
        ``window_s`` and ``outlier_s`` are used.
    slope
        Fix the slope (a stretch too short for its own drift) instead of fitting it.

    Returns
    -------
    a, b, rejected
        Intercept (s), slope (host s per device s) and the number of windows rejected.
    """
    b = 1.0 if slope is None else slope
    rejected = 0
    for _ in range(3):  # the minima depend on the slope: a few rounds settle it
        wx, wz = window_minima(x, y - b * x, p.window_s)
        wy = wz + b * wx
        keep = np.ones(wx.size, bool)
        for _ in range(2):
            if slope is None and np.count_nonzero(keep) >= 2 and np.ptp(wx[keep]) > 0:
                b_new, a = np.polyfit(wx[keep], wy[keep], 1)
            else:
                b_new = b
                a = float(np.median(wy[keep] - b * wx[keep]))
            resid = wy - (a + b_new * wx)
            new_keep = np.abs(resid) <= max(p.outlier_s, 5 * 1.4826 * np.median(np.abs(resid)))
            if new_keep.sum() < max(2, keep.size // 2) or np.array_equal(new_keep, keep):
                break
            keep = new_keep
        rejected = int(keep.size - keep.sum())
        settled = abs(b_new - b) < 1e-9
        b = float(b_new)
        if settled:
            break
    return float(a), b, rejected


def mean_fit_host_ns(device: ArrayLike, host_ns: ArrayLike, units_per_s: float) -> FloatArray:
    """The naive mapping: a least-squares line through every (device, host) pair.

    Biased late by the mean receive latency and not robust to late bursts; kept as the baseline
    of ``benchmarks/bench_align.py`` and the tests.
    """
    d = np.asarray(device, dtype=np.float64) / units_per_s
    h = np.asarray(host_ns, dtype=np.int64)
    b, a = np.polyfit(d - d[0], (h - h[0]) * 1e-9, 1)
    return h[0] + (a + b * (d - d[0])) * 1e9
