"""The session update: a closed-form Bayesian fit of a session's error curve."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rig.estimator.session_calibration import (
    ROUTINE_PHASES,
    SessionFit,
    SessionPrior,
    binned,
    fit_session,
    hat_basis,
    known_values,
)

KNOTS = tuple(np.linspace(0.0, 120.0, 7))
PRIOR = SessionPrior(KNOTS, curve_sd=3.0, direction_sd=1.0, bin_width=10.0,
                     residual_sd={"camera": 0.5, "none": 0.5})  # fmt: skip


def _session_error(m: np.ndarray) -> np.ndarray:
    """A smooth, nonlinear session error: a joint that takes more of the total mid-range."""
    return 4.0 * np.sin(np.pi * m / 120.0) + 0.02 * m


def _routine(seed: int = 0, n: int = 400):
    rng = np.random.default_rng(seed)
    pred = np.concatenate([np.linspace(0, 120, n // 2), np.linspace(120, 0, n // 2)])
    direction = np.repeat([1.0, -1.0], n // 2)
    truth = pred + _session_error(pred) + 0.8 * direction + 0.3 * rng.standard_normal(n)
    return pred, truth, direction


def test_hats_interpolate_and_sum_to_one() -> None:
    h = hat_basis([0.0, 10.0, 20.0, 200.0, -5.0], KNOTS)
    np.testing.assert_allclose(h.sum(axis=1), 1.0)
    np.testing.assert_allclose(h[1, :2], [0.5, 0.5])
    assert h[3, -1] == 1.0 and h[4, 0] == 1.0  # clamped outside the knots


def test_camera_labels_recover_the_session_curve_and_the_loop() -> None:
    pred, truth, direction = _routine()
    fit = fit_session(pred, truth, PRIOR, "camera", direction)
    grid = np.linspace(0, 120, 25)
    for d in (1.0, -1.0):
        value, _ = fit.apply(grid, np.zeros_like(grid), d)
        expected = grid + _session_error(grid) + 0.8 * d
        assert np.max(np.abs(value - expected)) < 0.7
    before = np.sqrt(np.mean((pred - truth) ** 2))
    after = np.sqrt(np.mean((fit.apply(pred, 0.0, direction)[0] - truth) ** 2))
    assert after < 0.25 * before


def test_no_data_returns_the_prior_and_the_deployed_model() -> None:
    fit = fit_session(np.array([]), np.array([]), PRIOR, "none")
    assert fit.weights == (0.0,) * (2 * len(KNOTS))
    value, std = fit.apply(30.0, 1.0)
    assert value == pytest.approx(30.0)
    # The prior's own uncertainty widens the interval: the model is not yet adapted.
    assert std > 3.0


def test_rest_alone_pins_the_first_knot_and_leaves_the_far_range_to_the_prior() -> None:
    pred, truth, direction = _routine()
    phase = np.array([ROUTINE_PHASES[0]] * 40 + [ROUTINE_PHASES[1]] * 360)
    pred[:40], truth[:40], direction[:40] = -2.0, 0.0, 1.0  # at rest the model reads -2 deg
    known = known_values("theta_total_deg", phase, "none")
    assert np.isnan(known[40:]).all() and (known[:40] == 0.0).all()
    fit = fit_session(pred, known, PRIOR, "none", direction)
    assert fit.apply(-2.0, 0.0, 1.0)[0] == pytest.approx(0.0, abs=0.6)
    far_sd = np.sqrt(fit.cov[len(KNOTS) - 1][len(KNOTS) - 1])
    assert far_sd == pytest.approx(PRIOR.curve_sd, rel=0.05)


def test_bins_count_a_slow_ramp_once_per_posture_and_direction() -> None:
    pred = np.repeat([5.0, 15.0, 25.0], 100)
    direction = np.tile(np.repeat([1.0, -1.0], 50), 3)
    p, d, r = binned(pred, pred + 1.0, direction, width=10.0)
    assert p.size == 6
    np.testing.assert_allclose(sorted(set(p)), [5.0, 15.0, 25.0])
    np.testing.assert_allclose(sorted(d), [-1, -1, -1, 1, 1, 1])
    np.testing.assert_allclose(r, 1.0)


def test_fit_and_prior_round_trip_through_json() -> None:
    pred, truth, direction = _routine(seed=3)
    fit = fit_session(pred, truth, PRIOR, "camera", direction)
    assert SessionFit.from_json(fit.to_json()) == fit
    assert SessionPrior.from_json(PRIOR.to_json()) == PRIOR
    sized = dataclasses.replace(
        PRIOR, knot_sd=tuple(np.linspace(0.5, 4.0, len(KNOTS))), bin_noise_sd=0.4,
        residual_sd={"uncalibrated": 1.0, "camera": 0.5, "none": 0.9},
        interval_scale={"uncalibrated": 1.2, "camera": 0.8, "none": 1.1},
    )  # fmt: skip
    assert SessionPrior.from_json(sized.to_json()) == sized
    with pytest.raises(ValueError, match="knot_sd: 3 values for 7 knots"):
        SessionPrior.from_json({**sized.to_json(), "knot_sd": [1.0, 2.0, 3.0]})
    trusting = dataclasses.replace(sized, noise_scale={"camera": 0.25})
    assert SessionPrior.from_json(trusting.to_json()) == trusting
    assert trusting.noise_sd("camera") == pytest.approx(0.1) and trusting.noise_sd("none") == 0.4
    # The trusted update moves further towards the routine than the measured noise lets it.
    far, near = (fit_session(pred, truth, p, "camera", direction) for p in (sized, trusting))
    err = [np.sqrt(np.mean((f.apply(pred, 0.0, direction)[0] - truth) ** 2)) for f in (far, near)]
    assert err[1] < err[0]
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match=r"noise_scale\.camera"):
            SessionPrior.from_json({**trusting.to_json(), "noise_scale": {"camera": bad}})


def test_older_priors_and_fits_read_as_before() -> None:
    """A prior or fit written before the interval keys: the same covariance and std."""
    data = PRIOR.to_json()
    assert not {"knot_sd", "interval_scale", "bin_noise_sd"} & set(data)
    prior = SessionPrior.from_json(data)
    assert prior.predictive() is None  # the estimator keeps the constant session shift
    k = len(KNOTS)
    np.testing.assert_allclose(np.diag(prior.covariance())[:k], PRIOR.curve_sd**2)
    # One loop width for the range, as the one direction term was: every v_k the same draw.
    np.testing.assert_allclose(prior.covariance()[k:, k:], PRIOR.direction_sd**2)
    assert prior.noise_sd("camera") == 0.5  # the update's noise: the residual, as before
    pred, truth, direction = _routine(seed=4)
    fit = fit_session(pred, truth, prior, "camera", direction)
    old = {k: v for k, v in fit.to_json().items() if k != "cov_scale"}
    assert SessionFit.from_json(old).cov_scale == 1.0
    assert SessionFit.from_json(old).apply(40.0, 0.3, 1.0) == fit.apply(40.0, 0.3, 1.0)


def test_the_prior_predictive_is_tight_at_rest_and_scaled() -> None:
    sized = dataclasses.replace(
        PRIOR, knot_sd=(0.2, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0),
        residual_sd={"uncalibrated": 0.3}, interval_scale={"uncalibrated": 2.0},
    )  # fmt: skip
    interval = sized.predictive()
    assert interval is not None and interval.weights == (0.0,) * (2 * len(KNOTS))
    value, std = interval.apply(np.array([0.0, 120.0]), 0.1, 0.0)
    np.testing.assert_allclose(value, [0.0, 120.0])  # the deployed value, unchanged
    # var = net^2 + scale^2 * knot_sd^2 + residual^2 at a knot, direction 0.
    np.testing.assert_allclose(std**2, 0.1**2 + 4.0 * np.array([0.2, 6.0]) ** 2 + 0.3**2)


def test_unknown_label_mode_is_refused() -> None:
    with pytest.raises(ValueError, match="labels"):
        fit_session(np.zeros(3), np.zeros(3), PRIOR, "kinect")


def test_a_noisy_rest_is_one_observation_not_a_slope() -> None:
    # Without a camera only the rest is known (truth 0 deg), and the estimate there scatters
    # with the session's sensor noise (here 0-30 deg, a noisy present load). The update must
    # move the estimate at rest by the scatter's mean and leave the rest of the range to the
    # prior, not read the scatter as a steep session curve near rest.
    rng = np.random.default_rng(4)
    pred = 15.0 + 15.0 * rng.uniform(-1.0, 1.0, 300)
    fit = fit_session(pred, np.zeros_like(pred), PRIOR, "none", np.ones_like(pred))
    at_rest, _ = fit.apply(np.mean(pred), 0.0, 1.0)
    assert at_rest < np.mean(pred) - 2.0  # pulled towards the known 0 deg
    shift = [fit.apply(m, 0.0, 1.0)[0] - m for m in (0.0, 20.0, 30.0)]
    assert np.ptp(shift) < 1.0  # no slope of -1 across the scatter
    # The pose's scatter is its noise: a tight rest is trusted more than a noisy one.
    tight = fit_session(np.full(300, 15.0), np.zeros(300), PRIOR, "none", np.ones(300))
    assert np.trace(np.asarray(tight.cov)) < np.trace(np.asarray(fit.cov))
    assert abs(tight.apply(15.0, 0.0, 1.0)[0]) < 3.0


def test_the_live_scalar_path_scales_the_curve_as_the_array_path() -> None:
    from rig.estimator.scalar_path import ScalarFit

    pred, truth, direction = _routine(seed=5)
    sized = dataclasses.replace(PRIOR, interval_scale={"camera": 1.3})
    fit = fit_session(pred, truth, sized, "camera", direction)
    assert fit.cov_scale == 1.3
    scalar = ScalarFit(fit)
    rng = np.random.default_rng(11)
    for v in [*rng.uniform(-20.0, 140.0, 50), 0.0, 120.0]:
        for d in (1.0, -1.0, 0.0, math.nan):
            got = scalar(float(v), 0.4, d)
            want = fit.apply(np.array([v]), 0.4, np.array([d]))
            assert got == pytest.approx((want[0][0], want[1][0]), rel=1e-12, abs=1e-12)


def test_a_loop_that_widens_along_the_range_is_learned_per_knot() -> None:
    # The sheath's loop is narrow near rest and wide mid-range: a half-width per knot follows
    # it; one width for the range (a prior written without direction_knot_sd) cannot.
    rng = np.random.default_rng(6)
    pred, _, direction = _routine()

    def half_width(m: np.ndarray) -> np.ndarray:
        return 0.2 + 2.0 * np.sin(np.pi * m / 120.0) ** 2

    truth = pred + _session_error(pred) + direction * half_width(pred)
    truth = truth + 0.3 * rng.standard_normal(pred.size)
    per_knot = dataclasses.replace(PRIOR, direction_knot_sd=(1.5,) * len(KNOTS))
    grid = np.linspace(0, 120, 25)
    worst = {}
    for name, prior in (("per knot", per_knot), ("one width", PRIOR)):
        fit = fit_session(pred, truth, prior, "camera", direction)
        worst[name] = max(
            float(np.max(np.abs(fit.apply(grid, 0.0, d)[0] - grid - _session_error(grid)
                                - d * half_width(grid))))
            for d in (1.0, -1.0)
        )  # fmt: skip
    assert worst["per knot"] < 0.6 < 1.0 < worst["one width"]
