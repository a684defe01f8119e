"""Streams sampled at the camera's exposure instants, on one host timeline. Pure numpy.

Continuous streams (board 200 Hz, motors 50 Hz, stage) are interpolated linearly between the two
samples around each instant; an instant whose neighbours are further apart than the stream's
gap tolerance gets no value (NaN and the reason ``gap``), and one before the first or after the
last sample of a stream gets ``outside`` (a truncated recording ends there). One
``np.searchsorted`` per stream does all of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Per-instant status codes of :func:`sample_linear`.
OK, GAP, OUTSIDE = 0, 1, 2
STATUS_NAMES = {OK: "ok", GAP: "gap", OUTSIDE: "outside"}


@dataclass(frozen=True)
class Gap:
    """An interval of a stream with no sample, longer than its tolerance (host ns)."""

    stream: str
    start_ns: int
    end_ns: int

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9

    def as_dict(self, t0_ns: int = 0) -> dict[str, float | str]:
        """JSON-ready, times in s relative to ``t0_ns``."""
        return {
            "stream": self.stream,
            "start_s": round((self.start_ns - t0_ns) * 1e-9, 6),
            "end_s": round((self.end_ns - t0_ns) * 1e-9, 6),
            "duration_s": round(self.duration_s, 6),
        }


def sorted_stream(t_ns: ArrayLike, values: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``(t, values)`` in time order (stable), values as a float ``(n, k)`` array."""
    t = np.asarray(t_ns, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    v = v.reshape(t.size, -1)
    if t.size > 1 and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
    return t, v


def sample_linear(
    t_ns: ArrayLike, values: ArrayLike, query_ns: ArrayLike, max_gap_ns: float
) -> tuple[FloatArray, NDArray[np.int8]]:
    """Linear interpolation of a stream at ``query_ns``, refusing to bridge gaps.

    Parameters
    ----------
    t_ns
        Sample instants on the host clock, ns, ascending.
    values
        ``(n,)`` or ``(n, k)`` sample values.
    query_ns
        Instants to sample at, ns.
    max_gap_ns
        Largest spacing of the two neighbours to interpolate across.

    Returns
    -------
    out
        ``(m, k)`` values, NaN where the status is not ``OK``.
    status
        ``OK``, ``GAP`` or ``OUTSIDE`` per query.
    """
    t = np.asarray(t_ns, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64).reshape(t.size, -1)
    q = np.asarray(query_ns, dtype=np.float64)
    out = np.full((q.size, v.shape[1]), np.nan)
    status = np.full(q.size, OUTSIDE, np.int8)
    if t.size == 0:
        return out, status
    if t.size == 1:
        hit = q == t[0]
        out[hit] = v[0]
        status[hit] = OK
        return out, status
    i1 = np.clip(np.searchsorted(t, q, side="right"), 1, t.size - 1)
    i0 = i1 - 1
    inside = (q >= t[0]) & (q <= t[-1])
    span = t[i1] - t[i0]
    # A query on a sample takes it as it is, however far the other neighbour.
    exact = (q == t[i0]) | (q == t[i1])
    gap = inside & (span > max_gap_ns) & ~exact
    ok = inside & ~gap
    w = np.where(span > 0, (q - t[i0]) / np.where(span > 0, span, 1.0), 0.0)[:, None]
    interp = v[i0] + w * (v[i1] - v[i0])
    out[ok] = interp[ok]
    status[gap] = GAP
    status[ok] = OK
    return out, status


def sample_previous(t_ns: ArrayLike, query_ns: ArrayLike) -> NDArray[np.int64]:
    """Index of the last sample at or before each query (``-1`` before the first): for values
    that hold until the next sample (a phase, a surface)."""
    t = np.asarray(t_ns, dtype=np.float64)
    return np.searchsorted(t, np.asarray(query_ns, dtype=np.float64), side="right") - 1


def find_gaps(t_ns: ArrayLike, max_gap_ns: float, stream: str) -> list[Gap]:
    """Every spacing of ``t_ns`` (ascending) longer than ``max_gap_ns``."""
    t = np.asarray(t_ns, dtype=np.float64)
    if t.size < 2:
        return []
    idx = np.flatnonzero(np.diff(t) > max_gap_ns)
    return [Gap(stream, int(t[i]), int(t[i + 1])) for i in idx]
