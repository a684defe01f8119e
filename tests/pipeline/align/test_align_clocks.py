"""Clock fits and resampling on synthetic streams whose true instants are known exactly."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.align.clocks import (
    ClockFitError,
    ClockFitParams,
    fit_clock,
    mean_fit_host_ns,
    unwrap_and_split,
)
from pipeline.align.resample import GAP, OK, OUTSIDE, find_gaps, sample_linear, sample_previous

T0_NS = 5_000_000_000


def stream(
    seed: int = 0,
    duration_s: float = 30.0,
    rate_hz: float = 200.0,
    drift_ppm: float = 4000.0,
    offset_s: float = 12.0,
    units_per_s: float = 1e6,
    wrap: int | None = None,
    latency_min_ms: float = 0.1,
    latency_mean_ms: float = 0.6,
    reset_at_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(device, host_ns, true_ns)`` of a device sampling on its own drifting clock."""
    rng = np.random.default_rng(seed)
    rate = 1.0 + drift_ppm * 1e-6
    # Samples are evenly spaced in device time, so in true time by 1 / (rate_hz * rate).
    true_ns = T0_NS + np.arange(0.0, duration_s, 1.0 / (rate_hz * rate)) * 1e9
    t_s = (true_ns - T0_NS) * 1e-9
    dev = offset_s + t_s * rate
    if reset_at_s is not None:
        after = t_s >= reset_at_s
        dev[after] = (t_s[after] - reset_at_s) * rate  # restarts at 0
    device = np.floor(dev * units_per_s).astype(np.int64)
    if wrap:
        device %= wrap
    extra = rng.gamma(2.0, (latency_mean_ms - latency_min_ms) / 2.0, true_ns.size)
    host = true_ns + (latency_min_ms + np.minimum(extra, 3.0)) * 1e6
    host = np.maximum.accumulate(np.round(host)).astype(np.int64)  # a stream never reorders
    return device, host, true_ns


def test_lower_envelope_recovers_instants_and_drift() -> None:
    device, host, true_ns = stream(drift_ppm=-4300.0)
    fit = fit_clock(device, host, units_per_s=1e6, name="board")
    err_ms = (fit.host_time_ns - true_ns) * 1e-6
    # Only the smallest latency (0.1 ms) is left: the envelope cannot tell it from an offset.
    assert np.abs(err_ms).max() < 0.2
    assert fit.drift_ppm == pytest.approx(-4300.0, abs=2.0)
    assert fit.resets == [] and fit.wraps == 0
    assert fit.residual_ms.min() > -0.05  # nothing arrives before it was sent
    # The mean fit is late by the mean latency: worse, which is why the envelope is used.
    naive_ms = (mean_fit_host_ns(device, host, 1e6) - true_ns) * 1e-6
    assert np.abs(naive_ms).max() > 2 * np.abs(err_ms).max()
    assert np.mean(naive_ms) > 0.4


def test_late_burst_does_not_move_the_envelope() -> None:
    device, host, true_ns = stream(seed=1)
    t_s = (true_ns - T0_NS) * 1e-9
    burst = (t_s > 10.0) & (t_s < 12.5)  # the host stalls: 2.5 s of messages 20 ms late
    host = host + np.where(burst, 20_000_000, 0)
    host = np.maximum.accumulate(host)
    fit = fit_clock(device, host, units_per_s=1e6)
    assert np.abs(fit.host_time_ns - true_ns).max() * 1e-6 < 0.2
    naive = mean_fit_host_ns(device, host, 1e6)
    assert np.abs(naive - true_ns).max() * 1e-6 > 1.0


def test_wrapping_millisecond_tick() -> None:
    # The XL430 Realtime Tick: ms, wraps at 32768; 100 s at 50 Hz wraps three times.
    device, host, true_ns = stream(
        seed=2, duration_s=100.0, rate_hz=50.0, drift_ppm=40.0, offset_s=20.0,
        units_per_s=1e3, wrap=32768,
    )  # fmt: skip
    assert np.any(np.diff(device) < 0)
    fit = fit_clock(device, host, units_per_s=1e3, wrap=32768)
    assert fit.wraps == 3 and fit.resets == []
    assert np.abs(fit.host_time_ns - true_ns).max() * 1e-6 < 1.0  # 1 ms counts


def test_reset_starts_a_new_segment() -> None:
    device, host, true_ns = stream(seed=3, reset_at_s=17.0, wrap=2**32)
    fit = fit_clock(device, host, units_per_s=1e6, wrap=2**32)
    first_after = int(np.argmax((true_ns - T0_NS) * 1e-9 >= 17.0))
    assert fit.resets == [first_after] and fit.wraps == 0
    assert [s.own_drift for s in fit.segments] == [True, True]
    assert np.abs(fit.host_time_ns - true_ns).max() * 1e-6 < 0.2
    assert all(s.drift_ppm == pytest.approx(4000.0, abs=5.0) for s in fit.segments)


def test_short_segment_after_a_reset_borrows_the_drift() -> None:
    device, host, true_ns = stream(seed=4, duration_s=20.0, reset_at_s=19.98)
    fit = fit_clock(device, host, units_per_s=1e6)
    assert len(fit.resets) == 1
    assert [s.own_drift for s in fit.segments] == [True, False]
    assert fit.notes and "drift of the longest segment" in fit.notes[0]
    assert np.abs(fit.host_time_ns - true_ns).max() * 1e-6 < 0.5


def test_unwrap_tells_a_wrap_from_a_jump() -> None:
    host = T0_NS + np.arange(6) * 10_000_000  # 10 ms steps; a 1000-count (1 s) ms counter
    device_s, starts, wraps = unwrap_and_split([970, 980, 990, 0, 10, 20], host, 1e3, wrap=1000)
    assert wraps == 1 and starts.tolist() == [0]  # 990 -> 0 is 10 ms on: a wrap
    np.testing.assert_allclose(np.diff(device_s), 0.01)
    _, starts, wraps = unwrap_and_split([970, 980, 990, 500, 510, 520], host, 1e3, wrap=1000)
    assert wraps == 0 and starts.tolist() == [0, 3]  # 990 -> 500 is no 10 ms: a jump


@pytest.mark.parametrize(
    ("device", "message"),
    [
        (np.full(400, 123456), "does not advance"),
        (np.random.default_rng(0).integers(0, 2**31, 400), "jumps"),
        (np.arange(400) * 2500, "drift"),  # a clock at half speed is no clock
    ],
)
def test_unfittable_clocks_are_refused(device: np.ndarray, message: str) -> None:
    host = T0_NS + np.arange(400) * 5_000_000
    with pytest.raises(ClockFitError, match=message):
        fit_clock(device, host, units_per_s=1e6, name="board")


def test_too_few_samples_and_bad_shapes_are_refused() -> None:
    with pytest.raises(ClockFitError, match="board: 5 samples"):
        fit_clock(np.arange(5), np.arange(5) * 1000, units_per_s=1e6, name="board")
    with pytest.raises(ClockFitError, match="differ in shape"):
        fit_clock(np.arange(20), np.arange(19), units_per_s=1e6)
    with pytest.raises(ClockFitError, match="backwards"):
        fit_clock(np.arange(20), np.arange(20)[::-1], units_per_s=1e6)


def test_scatter_beyond_tolerance_is_refused() -> None:
    device, host, _ = stream(seed=5, latency_mean_ms=40.0)
    host = host + np.random.default_rng(5).integers(0, 200_000_000, host.size)
    host = np.maximum.accumulate(host)
    params = ClockFitParams(max_residual_s=0.05, reset_tolerance_s=1.0)
    with pytest.raises(ClockFitError, match="scatter"):
        fit_clock(device, host, units_per_s=1e6, params=params)


# --------------------------------------------------------------------------------------------
# Resampling


def test_sample_linear_interpolates_and_refuses_gaps() -> None:
    t = np.array([0.0, 10.0, 20.0, 100.0, 110.0])
    v = np.column_stack([t * 2.0, -t])
    q = np.array([-1.0, 0.0, 5.0, 20.0, 50.0, 105.0, 110.0, 111.0])
    out, status = sample_linear(t, v, q, max_gap_ns=15.0)
    assert status.tolist() == [OUTSIDE, OK, OK, OK, GAP, OK, OK, OUTSIDE]
    ok = status == OK
    np.testing.assert_allclose(out[ok, 0], 2.0 * q[ok])
    np.testing.assert_allclose(out[ok, 1], -q[ok])
    assert np.isnan(out[~ok]).all()
    gaps = find_gaps(t, 15.0, "board")
    assert [(g.stream, g.start_ns, g.end_ns) for g in gaps] == [("board", 20, 100)]
    assert sample_previous(t, q).tolist() == [-1, 0, 0, 2, 2, 3, 4, 4]
