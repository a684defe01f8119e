"""Device clocks onto the host clock: unwrap, find resets, fit the lower envelope. Pure numpy.

Every device stamps its samples with its own counter (board ``micros()``, the motors' Realtime
Tick in ms, the camera's device clock in us); the host stamps each sample when it *receives* it.
The receive latency is one-sided (a USB message is never early), so the host time of a sample is
``offset + rate * device_time + latency`` with ``latency >= 0``: the mapping is the **lower
envelope** of the (device, host) pairs, not their mean. A least-squares line through all pairs is
biased late by the mean latency and pulled around by every late burst.

:func:`fit_clock` does it in four vectorised steps:

1. unwrap the counter (a step that goes backwards by about the modulus while the host moved on
   is a wrap);
2. split at resets: a step whose device advance disagrees with the host's advance by more than
   ``reset_tolerance_s`` (plus ``max_drift_ppm`` of the step) starts a new segment, since the
   device restarted (power cycle, USB re-enumeration) or jumped;
3. per segment, the minimum of ``host - device`` in windows of ``window_s``, a line through those
   minima, windows far off it rejected (a burst of late messages, a glitch), refit; the slope is
   the drift, the intercept the offset plus the smallest latency;
4. estimate each sample's instant on the host clock from its device time, plus half a device
   count (a counter reads the floor of its instant).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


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
            "residual_ms": {**pct, "max": float(r.max()) if r.size else None},
            "notes": list(self.notes),
        }


def unwrap_and_split(
    device: ArrayLike,
    host_ns: ArrayLike,
    units_per_s: float,
    wrap: int | None = None,
    reset_tolerance_s: float = 0.02,
    max_drift_ppm: float = 20000.0,
) -> tuple[FloatArray, IntArray, int]:
    """Unwrapped device time (s) and the first index of every segment between resets.

    Returns
    -------
    device_s
        Device time in seconds, unwrapped and continuous within each segment.
    starts
        Index of the first sample of each segment (``starts[0] == 0``).
    wraps
        Number of wraps found.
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
    reset = np.abs(step - host_step) > tol
    wraps = int(np.count_nonzero(n_wrap[~reset]))
    step[reset] = 0.0  # a segment restarts its own origin; the value is not used across it
    device_s = (d[0] + np.concatenate([[0.0], np.cumsum(step)])) / units_per_s
    starts = np.concatenate([[0], np.flatnonzero(reset) + 1]).astype(np.int64)
    # Within a segment the device time must be its own reading: re-anchor after each reset.
    for s in starts[1:]:
        device_s[s:] += (d[s] / units_per_s) - device_s[s]
    return device_s, starts, wraps


def _window_minima(x: FloatArray, z: FloatArray, window_s: float) -> tuple[FloatArray, FloatArray]:
    """Per window of ``x`` (sorted): the ``x`` and value of the smallest ``z``."""
    span = float(x[-1] - x[0])
    # Enough samples per window to catch a low-latency one: short segments get wider windows.
    n_win = max(1, min(int(span // window_s), x.size // 5))
    win = np.minimum(((x - x[0]) * (n_win / span if span > 0 else 0.0)).astype(np.int64), n_win - 1)
    order = np.lexsort((z, win))
    first = np.flatnonzero(np.diff(win[order], prepend=-1))
    pick = order[first]
    return x[pick], z[pick]


def _fit_segment(
    x: FloatArray, y: FloatArray, p: ClockFitParams, slope: float | None
) -> tuple[float, float, int]:
    """Lower-envelope line ``y = a + b x`` of one segment (x, y in s from the segment start)."""
    b = 1.0 if slope is None else slope
    rejected = 0
    for _ in range(3):  # the minima depend on the slope: a few rounds settle it
        wx, wz = _window_minima(x, y - b * x, p.window_s)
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
        b = float(b_new)
    return float(a), b, rejected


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
    if not np.all(np.isfinite(d.astype(np.float64))):
        raise ClockFitError(f"{name}: device times contain NaN or infinity")
    if np.any(np.diff(h) < 0):
        raise ClockFitError(f"{name}: host receive times go backwards")
    device_s, starts, wraps = unwrap_and_split(
        d.astype(np.int64), h, units_per_s, wrap, p.reset_tolerance_s, p.max_drift_ppm
    )
    if starts.size - 1 > p.max_resets:
        raise ClockFitError(
            f"{name}: the device clock jumps {starts.size - 1} times against the host clock "
            f"(more than {p.max_resets}): its timestamps are not a clock"
        )
    stops = np.append(starts[1:], d.size)
    lengths = stops - starts
    order = np.argsort(-lengths, kind="stable")
    segments: list[ClockSegment | None] = [None] * starts.size
    slope_ref: float | None = None
    rejected = 0
    notes: list[str] = []
    for k in order:  # the longest segment first: short ones borrow its drift
        s, e = int(starts[k]), int(stops[k])
        x = device_s[s:e] - device_s[s]
        y = (h[s:e] - h[s]).astype(np.float64) * 1e-9
        own = bool(e - s >= p.min_points and np.ptp(x) > 0)
        if not own and slope_ref is None:
            raise ClockFitError(
                f"{name}: the device clock does not advance (span {np.ptp(x):.3g} s over "
                f"{e - s} samples): cannot fit its drift"
            )
        a, b, rej = _fit_segment(x, y, p, None if own else slope_ref)
        rejected += rej
        drift = (1.0 / b - 1.0) * 1e6 if b > 0 else np.inf
        if not abs(drift) <= p.max_drift_ppm:
            raise ClockFitError(
                f"{name}: fitted drift {drift:.0f} ppm on samples {s}-{e} is beyond "
                f"{p.max_drift_ppm:.0f} ppm: the device times do not follow the host clock"
            )
        if slope_ref is None:
            slope_ref = b
        if not own:
            notes.append(f"segment {s}-{e}: {e - s} samples, drift of the longest segment used")
        segments[k] = ClockSegment(s, e, float(device_s[s]), int(h[s] + round(a * 1e9)), b, own)
    est = np.empty(d.size, np.float64)
    for seg in segments:
        assert seg is not None
        x = device_s[seg.start : seg.stop] - seg.d0_s + 0.5 / units_per_s
        est[seg.start : seg.stop] = seg.h0_ns + seg.slope * x * 1e9
    residual_ms = (h - est) * 1e-6
    p99 = float(np.percentile(residual_ms, 99))
    if p99 > p.max_residual_s * 1e3:
        raise ClockFitError(
            f"{name}: receive times scatter {p99:.1f} ms (p99) above the fitted clock, more "
            f"than {p.max_residual_s * 1e3:.0f} ms: the clock cannot be fitted"
        )
    return ClockFit(
        device=name,
        host_time_ns=est,
        residual_ms=residual_ms,
        segments=[s for s in segments if s is not None],
        resets=[int(s) for s in starts[1:]],
        wraps=wraps,
        rejected_windows=rejected,
        notes=notes,
    )


def mean_fit_host_ns(device: ArrayLike, host_ns: ArrayLike, units_per_s: float) -> FloatArray:
    """The naive mapping: a least-squares line through every (device, host) pair.

    Biased late by the mean receive latency and not robust to late bursts; kept as the baseline
    of ``benchmarks/bench_align.py`` and the tests.
    """
    d = np.asarray(device, dtype=np.float64) / units_per_s
    h = np.asarray(host_ns, dtype=np.int64)
    b, a = np.polyfit(d - d[0], (h - h[0]) * 1e-9, 1)
    return h[0] + (a + b * (d - d[0])) * 1e9
