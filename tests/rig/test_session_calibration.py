"""The session update: a closed-form Bayesian fit of a session's offset and gain."""

from __future__ import annotations

import numpy as np
import pytest

from rig.session_calibration import (
    ROUTINE_PHASES,
    SessionFit,
    SessionPrior,
    binned,
    fit_session,
    known_values,
)

PRIOR = SessionPrior(
    offset_sd=2.0, gain_sd=0.1, centre=0.0, bin_width=10.0,
    residual_sd={"camera": 0.5, "none": 0.5},
)  # fmt: skip


def _routine(offset: float, gain: float, seed: int = 0, n: int = 400):
    rng = np.random.default_rng(seed)
    pred = np.concatenate([np.linspace(0, 120, n // 2), np.linspace(120, 0, n // 2)])
    truth = pred + offset + gain * (pred - PRIOR.centre) + 0.3 * rng.standard_normal(n)
    return pred, truth


def test_camera_labels_recover_the_session_line() -> None:
    pred, truth = _routine(1.5, -0.08)
    fit = fit_session(pred, truth, PRIOR, "camera")
    assert fit.offset == pytest.approx(1.5, abs=0.3)
    assert fit.gain == pytest.approx(-0.08, abs=0.02)
    value, _ = fit.apply(pred, np.zeros_like(pred))
    assert np.sqrt(np.mean((value - truth) ** 2)) < 0.5


def test_no_data_returns_the_prior_and_the_deployed_model() -> None:
    fit = fit_session(np.array([]), np.array([]), PRIOR, "none")
    assert (fit.offset, fit.gain) == (0.0, 0.0)
    assert fit.cov[0][0] == pytest.approx(PRIOR.offset_sd**2)
    value, std = fit.apply(30.0, 1.0)
    assert value == pytest.approx(30.0)
    # The prior's own uncertainty widens the interval: the model is not yet adapted.
    assert std > 1.0


def test_rest_alone_fixes_the_offset_and_leaves_the_gain_to_its_prior() -> None:
    pred, truth = _routine(2.0, 0.05, n=400)
    phase = np.array([ROUTINE_PHASES[0]] * 50 + [ROUTINE_PHASES[1]] * 350)
    pred[:50], truth[:50] = -2.0, 0.0  # at rest the deployed model reads -2 deg
    known = known_values("theta_total_deg", phase, "none")
    assert np.isnan(known[50:]).all() and (known[:50] == 0.0).all()
    fit = fit_session(pred, known, PRIOR, "none")
    value, _ = fit.apply(-2.0, 0.0)
    assert value == pytest.approx(0.0, abs=0.6)
    assert np.sqrt(fit.cov[1][1]) == pytest.approx(PRIOR.gain_sd, rel=0.05)


def test_bins_count_a_slow_ramp_once_per_posture() -> None:
    pred = np.repeat([5.0, 15.0, 25.0], 100)
    p, r = binned(pred, pred + 1.0, width=10.0)
    np.testing.assert_allclose(p, [5.0, 15.0, 25.0])
    np.testing.assert_allclose(r, [1.0, 1.0, 1.0])


def test_fit_round_trips_through_json() -> None:
    pred, truth = _routine(0.5, 0.02, seed=3)
    fit = fit_session(pred, truth, PRIOR, "camera")
    again = SessionFit.from_json(fit.to_json())
    assert again == fit
    assert SessionPrior.from_json(PRIOR.to_json()) == PRIOR


def test_unknown_label_mode_is_refused() -> None:
    with pytest.raises(ValueError, match="labels"):
        fit_session(np.zeros(3), np.zeros(3), PRIOR, "kinect")
