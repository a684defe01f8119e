"""Device clocks onto the host clock: unwrap, find resets, fit the lower envelope. Pure numpy.

Receive latency is one-sided (a USB message is never early), so a device's mapping onto the host
clock is the lower envelope of its (device time, host receive time) pairs, not their mean.
:func:`fit_clock` unwraps the counter, splits it at resets, fits a line through windowed minima
of ``host - device`` (rejecting windows off it) and places each sample on the host clock.
See docs/pipeline.md (align, clocks).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


__all__ = [
    "ClockFit",
    "ClockFitError",
    "ClockFitParams",
    "fit_clock",
    "mean_fit_host_ns",
    "unwrap_and_split",
]


class ClockFitError(ValueError):
    """A device clock cannot be mapped onto the host clock; the message says why."""


@dataclass(frozen=True)
class ClockFitParams:
    """Tolerances of :func:`fit_clock`."""

    #: Width of the windows whose minima trace the lower envelope, device seconds.
    window_s: float = 1.0
    #: Device-vs-host disagreement of one step beyond which the device clock was reset, s.
    reset_tolerance_s: float = 0.02
    #: Largest plausible oscillator error; a fitted drift beyond it means the clock is unusable.
    max_drift_ppm: float = 20000.0
    #: Fewest samples a segment needs to fit its own drift.
    min_points: int = 10
    #: A window minimum further than this above or below the fitted line is rejected, s.
    outlier_s: float = 0.005
    #: Give up when the 99th percentile of the envelope residual exceeds this, s.
    max_residual_s: float = 0.05
    #: Give up when more resets than this are found (garbage timestamps, not resets).
    max_resets: int = 10


@dataclass
class ClockSegment:
    """One stretch of samples between resets and its mapping ``host = h0 + slope * (d - d0)``."""

    start: int
    stop: int
    d0_s: float
    h0_ns: int
    slope: float
    #: Whether the drift was fitted on this segment (else borrowed from the longest one).
    own_drift: bool = True

    @property
    def drift_ppm(self) -> float:
        """Device rate error: device seconds per host second minus one, ppm."""
        return (1.0 / self.slope - 1.0) * 1e6


@dataclass
class ClockFit:
    """The fitted mapping of one device stream and how well it holds.

    Attributes
    ----------
    host_time_ns
        Estimated instant of every sample on the host clock (float ns, input order).
    residual_ms
        Host receive time minus the estimated instant, per sample (the receive latency above
        the smallest one; >= 0 up to noise).
    resets
        Sample indices where a new segment starts (the device clock was reset).
    wraps
        Counter wraps unwrapped.
    """

    device: str
    host_time_ns: FloatArray
    residual_ms: FloatArray
    segments: list[ClockSegment]
    resets: list[int]
    wraps: int
    rejected_windows: int = 0
    notes: list[str] = field(default_factory=list)
    #: Candidate breaks that were bursts of late receptions, not resets.
    late_bursts: int = 0

    @property
    def drift_ppm(self) -> float:
        """Drift of the longest segment, ppm."""
        return max(self.segments, key=lambda s: s.stop - s.start).drift_ppm

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures for the report."""
        r = self.residual_ms
        pct = {f"p{q}": float(np.percentile(r, q)) for q in (1, 50, 90, 99)} if r.size else {}
        return {
            "device": self.device,
            "n": int(r.size),
            "drift_ppm": round(self.drift_ppm, 3),
            "segments": [
                {
                    "start": s.start,
                    "stop": s.stop,
                    "device_start_s": s.d0_s,
                    "host_start_ns": s.h0_ns,
                    "drift_ppm": round(s.drift_ppm, 3),
                    "own_drift": bool(s.own_drift),
                }
                for s in self.segments
            ],
            "resets": list(self.resets),
            "wraps": self.wraps,
            "rejected_windows": self.rejected_windows,
            "late_bursts": self.late_bursts,
            "residual_ms": {**pct, "max": float(r.max()) if r.size else None},
            "notes": list(self.notes),
        }


@dataclass
class _Epoch:
    """Samples ``start:stop`` on one device clock mapping, and its line (absolute units)."""

    start: int
    stop: int
    d0_s: float = 0.0
    h0_s: float = 0.0
    slope: float = 1.0
    own: bool = True
    rejected: int = 0

    def residual_s(self, device_s: FloatArray, host_s: FloatArray) -> FloatArray:
        return host_s - (self.h0_s + self.slope * (device_s - self.d0_s))


def _fit_epoch(
    ep: _Epoch, device_s: FloatArray, host_s: FloatArray, p: ClockFitParams, slope: float | None
) -> _Epoch:
    x = device_s[ep.start : ep.stop]
    y = host_s[ep.start : ep.stop]
    own = bool(x.size >= p.min_points and np.ptp(x) > 0)
    a, b, rej = fit_envelope(x - x[0], y - y[0], p, None if own else (slope or 1.0))
    ep.d0_s, ep.h0_s, ep.slope, ep.own, ep.rejected = float(x[0]), float(y[0] + a), b, own, rej
    return ep


def _consistent(
    ep: _Epoch, seg: slice, device_s: FloatArray, host_s: FloatArray, tol: float
) -> bool:
    """Whether samples ``seg`` lie on ``ep``'s clock: their earliest reception is on its line."""
    r = ep.residual_s(device_s[seg], host_s[seg])
    return bool(abs(r.min()) <= tol)


#: How many epochs back a segment may return to (the segments of one latency burst).
_MAX_BURST_EPOCHS = 8


def _returns_to(
    epochs: list[_Epoch], seg: slice, device_s: FloatArray, host_s: FloatArray, tol: float
) -> int | None:
    """The earlier epoch ``seg`` returns to after a latency burst, or ``None``."""
    for k in range(len(epochs) - 2, max(-1, len(epochs) - 2 - _MAX_BURST_EPOCHS), -1):
        if not _consistent(epochs[k], seg, device_s, host_s, tol):
            continue
        burst = slice(epochs[k + 1].start, epochs[-1].stop)
        if epochs[k].residual_s(device_s[burst], host_s[burst]).min() >= -tol:
            return k
    return None


def _epochs(
    starts: IntArray, n: int, device_s: FloatArray, host_s: FloatArray, p: ClockFitParams
) -> list[_Epoch]:
    """Group the segments between candidate breaks into clock epochs (one per real reset).

    A segment starts a new epoch unless its earliest receptions lie on the current epoch's
    line. One that returns to an earlier epoch's line, after epochs whose samples all came late
    on that line, closes a latency burst (a late frame and the frames queued behind it break
    into several segments): the burst and the return are merged back into that earlier epoch.
    A reset never returns, since the device counter has restarted.
    """
    stops = np.append(starts[1:], n)
    tol = p.reset_tolerance_s
    epochs: list[_Epoch] = []
    for s, e in zip(starts.tolist(), stops.tolist(), strict=True):
        seg = slice(s, e)
        if epochs and _consistent(epochs[-1], seg, device_s, host_s, tol):
            epochs[-1].stop = e
        elif (k := _returns_to(epochs, seg, device_s, host_s, tol)) is not None:
            del epochs[k + 1 :]
            epochs[-1].stop = e
        else:
            epochs.append(_Epoch(s, e))
        slope = epochs[-2].slope if len(epochs) >= 2 else None
        _fit_epoch(epochs[-1], device_s, host_s, p, slope)
    return epochs


def fit_clock(
    device: ArrayLike,
    host_ns: ArrayLike,
    *,
    units_per_s: float,
    wrap: int | None = None,
    params: ClockFitParams | None = None,
    name: str = "device",
) -> ClockFit:
    """Map a device's sample stamps onto the host clock from (device, host receive) pairs.

    Parameters
    ----------
    device
        Device counter of each sample (integer units, possibly wrapping), in receive order.
    host_ns
        Host receive time of each sample, ns (monotonic clock).
    units_per_s
        Device counts per second (1e6 for microseconds, 1e3 for milliseconds).
    wrap
        Counter modulus (``2**32`` for Arduino ``micros()``, 32768 for the Realtime Tick).
    params
        Tolerances; :class:`ClockFitParams` defaults when ``None``.
    name
        Device name for messages.

    Raises
    ------
    ClockFitError
        Too few samples, a device clock that does not advance with the host (constant or
        garbage stamps: too many resets, drift beyond ``max_drift_ppm``), or an envelope whose
        residuals exceed ``max_residual_s``.
    """
    p = params or ClockFitParams()
    d = np.asarray(device)
    h = np.asarray(host_ns, dtype=np.int64)
    if d.shape != h.shape or d.ndim != 1:
        raise ClockFitError(f"{name}: device and host times differ in shape ({d.shape}, {h.shape})")
    if d.size < p.min_points:
        raise ClockFitError(f"{name}: {d.size} samples, at least {p.min_points} are needed")
    if d.dtype.kind not in "iu" and not np.all(np.isfinite(d.astype(np.float64))):
        raise ClockFitError(f"{name}: device times contain NaN or infinity")
    if np.any(np.diff(h) < 0):
        raise ClockFitError(f"{name}: host receive times go backwards")
    device_s, starts, wraps = unwrap_and_split(
        d.astype(np.int64), h, units_per_s, wrap, p.reset_tolerance_s, p.max_drift_ppm
    )
    # Two candidates per reset or late burst (a frame delivered late, the frames queued behind
    # it); stamps that are no clock break at most steps. A camera delivering a few percent of
    # its frames late breaks a good fraction of its steps, so the bound grows with the samples.
    if starts.size - 1 > 2 * p.max_resets + 20 + d.size // 2:
        raise ClockFitError(
            f"{name}: the device clock jumps {starts.size - 1} times against the host clock: "
            "its timestamps are not a clock"
        )
    host_s = (h - h[0]).astype(np.float64) * 1e-9
    if starts.size == 1 and np.ptp(device_s) <= 0:
        raise ClockFitError(
            f"{name}: the device clock does not advance (one value over {d.size} samples): "
            "cannot fit its drift"
        )
    epochs = _epochs(starts, d.size, device_s, host_s, p)
    if len(epochs) - 1 > p.max_resets:
        raise ClockFitError(
            f"{name}: {len(epochs) - 1} device clock resets (more than {p.max_resets}): its "
            "timestamps are not a clock"
        )
    # Short epochs take the drift of the longest one (same oscillator, too few samples).
    longest = max(epochs, key=lambda ep: ep.stop - ep.start)
    if not longest.own:
        raise ClockFitError(
            f"{name}: the device clock does not advance consistently (longest stretch "
            f"{longest.stop - longest.start} samples): cannot fit its drift"
        )
    notes: list[str] = []
    for ep in epochs:
        if ep is not longest and (not ep.own or ep.stop - ep.start < p.min_points):
            _fit_epoch(ep, device_s, host_s, replace(p, min_points=10**12), longest.slope)
            notes.append(
                f"samples {ep.start}-{ep.stop}: {ep.stop - ep.start} after a reset, drift of "
                "the longest segment used"
            )
        drift = (1.0 / ep.slope - 1.0) * 1e6 if ep.slope > 0 else np.inf
        if not abs(drift) <= p.max_drift_ppm:
            raise ClockFitError(
                f"{name}: fitted drift {drift:.0f} ppm on samples {ep.start}-{ep.stop} is beyond "
                f"{p.max_drift_ppm:.0f} ppm: the device times do not follow the host clock"
            )
    est = np.empty(d.size, np.float64)
    for ep in epochs:
        x = device_s[ep.start : ep.stop] - ep.d0_s + 0.5 / units_per_s
        est[ep.start : ep.stop] = h[0] + (ep.h0_s + ep.slope * x) * 1e9
    residual_ms = (h - est) * 1e-6
    # The median: late deliveries (a camera frame held up, the frames queued behind it) are a
    # minority far above the line, and the samples are still timed by the line; a clock that
    # does not fit puts most samples off it.
    p50 = float(np.median(residual_ms))
    if p50 > p.max_residual_s * 1e3:
        raise ClockFitError(
            f"{name}: receive times scatter {p50:.1f} ms (median) above the fitted clock, more "
            f"than {p.max_residual_s * 1e3:.0f} ms: the clock cannot be fitted"
        )
    segments = [
        ClockSegment(
            ep.start,
            ep.stop,
            float(device_s[ep.start]),
            int(h[0] + round((ep.h0_s + ep.slope * (device_s[ep.start] - ep.d0_s)) * 1e9)),
            ep.slope,
            ep.own and ep.stop - ep.start >= p.min_points,
        )
        for ep in epochs
    ]
    return ClockFit(
        device=name,
        host_time_ns=est,
        residual_ms=residual_ms,
        segments=segments,
        resets=[ep.start for ep in epochs[1:]],
        wraps=wraps,
        rejected_windows=sum(ep.rejected for ep in epochs),
        notes=notes,
        late_bursts=int(starts.size - len(epochs)),
    )


FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


# --------------------------------------------------------------------------------------------
# Device counters unwrapped, the lower envelope of (device, host receive) pairs, and the naive
# mean fit it replaces.
#
# Receive latency is one-sided, so the host receive time of a sample is its instant plus a
# non-negative delay: the minima of ``host - slope * device`` over short windows trace the
# instants (plus the smallest delay), and a line through them is the clock mapping. Pure numpy.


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
