"""The correction weight and the session shift, from the other held-out sessions only."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.evaluate.metrics import Z95
from pipeline.train.session_shift import choose_weight, shift_for_coverage, shrunk

pytestmark = pytest.mark.numerics

T = "theta_total_deg"


def _fold(rng: np.random.Generator, n: int, net_error: float, bias: float) -> pd.DataFrame:
    """Rows whose prior is off by ``bias`` and whose network correction is off by ``net_error``."""
    y = rng.uniform(0, 120, n)
    prior = y + bias + rng.normal(0, 0.5, n)
    net = (y - prior) + rng.normal(0, net_error, n)  # the right correction plus its own error
    return pd.DataFrame(
        {T: y, f"prior_{T}": prior, f"pred_{T}": prior + net, f"std_{T}": np.full(n, 0.3)}
    )


def test_a_correction_that_does_not_carry_is_dropped_and_one_that_does_is_kept() -> None:
    rng = np.random.default_rng(0)
    # The network fixes a real offset almost exactly on every session: keep it whole.
    good = [_fold(rng, 400, 0.2, bias) for bias in (3.0, -2.0, 4.0)]
    assert choose_weight(good, T) == 1.0
    # The network's correction is worse than the small error it corrects: the prior alone.
    bad = [_fold(rng, 400, 6.0, bias) for bias in (0.5, -0.3, 0.2)]
    assert choose_weight(bad, T) == 0.0
    pred, std = shrunk(bad[0], T, 0.0)
    np.testing.assert_array_equal(pred, bad[0][f"prior_{T}"])
    assert (std == 0).all()
    # No prior: nothing to shrink towards.
    assert choose_weight([f.drop(columns=f"prior_{T}") for f in bad], T) == 1.0


def test_the_shift_covers_95_percent_of_every_other_sessions_errors() -> None:
    rng = np.random.default_rng(1)
    # Three sessions whose errors differ in spread: the widest sets the shift.
    folds = [_fold(rng, 2000, sd, 0.0) for sd in (1.0, 2.0, 4.0)]
    s = shift_for_coverage(folds, T, 1.0)
    covered = []
    for f in folds:
        pred, std = shrunk(f, T, 1.0)
        covered.append(float(np.mean(np.abs(pred - f[T]) <= Z95 * np.hypot(std, s))))
    assert min(covered) >= 0.95 and abs(covered[2] - 0.95) < 0.002
    assert covered[0] > 0.999  # the calm sessions are over-covered, not the wild one under
    # Errors normal with sd ~4 in the widest session: the shift is about that sd.
    assert 3.7 < s < 4.3
    # Pooling the rows instead would have let the calm sessions shrink the interval.
    pooled_need = np.concatenate([((shrunk(f, T, 1.0)[0] - f[T]) / Z95) ** 2 for f in folds])
    assert np.sqrt(np.quantile(pooled_need, 0.95)) < 0.8 * s
    # A fold already covered needs no shift.
    calm = [_fold(rng, 500, 0.05, 0.0).assign(**{f"std_{T}": 5.0})]
    assert shift_for_coverage(calm, T, 1.0) == 0.0


def _timeline(rng: np.random.Generator, rest_direction: float) -> tuple[np.ndarray, ...]:
    """A session's values (deg), directions and phases: the routine (a rest, one close and
    release, labelled), then moves at random."""
    n_rest, n_ramp, n_later = 60, 400, 1200
    ramp = np.concatenate([np.linspace(0, 120, n_ramp // 2), np.linspace(120, 0, n_ramp // 2)])
    y = np.concatenate([np.zeros(n_rest), ramp, rng.uniform(0, 120, n_later)])
    direction = np.concatenate([np.full(n_rest, rest_direction), np.sign(np.gradient(ramp)),
                                rng.choice([-1.0, 1.0], n_later)])  # fmt: skip
    phase = ["rest[0]"] * n_rest + ["calibrate[1]"] * n_ramp + ["random[2]"] * n_later
    return y, direction, np.asarray(phase)


def _session(
    rng: np.random.Generator, offset: float, history_sd: float, fixes_sd: float = 0.0
) -> pd.DataFrame:
    """A session that begins with the routine (a rest, one close and release, labelled) and
    then moves at random: its prior is off by a constant ``offset`` (what a session curve
    learns) and by an error of ``fixes_sd`` from row to row, which the network corrects; the
    network halves the offset but adds an error of ``history_sd`` from row to row of its own
    (what no curve over the estimate can learn)."""
    y, direction, phase = _timeline(rng, 0.0)
    history = rng.normal(0, fixes_sd, y.size)
    prior = y + offset + history
    net = -0.5 * offset - history + rng.normal(0, history_sd, y.size)
    return pd.DataFrame({
        T: y, f"prior_{T}": prior, f"pred_{T}": prior + net, f"std_{T}": np.full(y.size, 0.3),
        "phase": phase, "direction": direction, "label_ok": True,
    })  # fmt: skip


def test_the_weight_for_the_daily_path_is_the_one_that_serves_it_after_the_routine() -> None:
    """A correction that halves every session's offset but adds its own scatter helps a session
    met uncalibrated, and only hurts one calibrated on its routine, whose curve takes the
    offset: the uncalibrated rule keeps it, the daily path's drops it."""
    from pipeline.train.session_shift import choose_calibrated_weight

    rng = np.random.default_rng(3)
    preds = {f"loso-s{i}": _session(rng, off, 1.5) for i, off in enumerate((6.0, -5.0, 7.0, -6.0))}
    assert choose_weight(list(preds.values()), T) == 1.0
    assert choose_calibrated_weight(preds, T) == 0.0
    # A correction of what the curve cannot take serves both: kept whole.
    fixes = {f"loso-s{i}": _session(rng, off, 0.1, fixes_sd=2.0)
             for i, off in enumerate((6.0, -5.0, 7.0))}  # fmt: skip
    assert choose_calibrated_weight(fixes, T) == 1.0
    # Two sessions leave each a prior of one other: not measured, the uncalibrated rule decides.
    assert choose_calibrated_weight(dict(list(preds.items())[:2]), T) is None
    assert choose_calibrated_weight({k: v.drop(columns=f"prior_{T}") for k, v in preds.items()},
                                    T) is None  # fmt: skip


def _curved_session(
    a: float, b: float, later_sd: float, later_curve: tuple | None
) -> tuple[pd.DataFrame, np.ndarray, np.ndarray]:
    """A session whose estimate ``m`` errs by the curve ``a + b m / 120`` on its labelled
    routine and, after it, by ``later_curve`` (the same curve where None) plus a scatter of
    ``later_sd`` that no curve over ``m`` can take: the same draws in every session, so the
    sessions differ only by their curves."""
    rng = np.random.default_rng(11)
    m, direction, phase = _timeline(rng, 1.0)
    la, lb = later_curve if later_curve is not None else (a, b)
    routine = np.asarray(phase) != "random[2]"
    err = np.where(routine, a + b * m / 120, la + lb * m / 120)
    err = err + np.where(routine, rng.normal(0, 0.2, m.size), rng.normal(0, later_sd, m.size))
    p = pd.DataFrame({T: m - err, "phase": phase, "direction": direction, "label_ok": True})
    return p, m, np.full(m.size, 0.3)


def test_the_camera_update_trusts_a_routine_that_shows_the_session_and_not_one_that_misleads() -> (
    None
):
    """Later rows scattered widely about the routine's own curve make ``bin_noise_sd`` large;
    where that curve is the session's, every held-out session is served better by trusting
    the routine more and the training sessions choose it; where the later rows follow another
    curve, trusting the routine more does not pay and the measured noise stays."""
    from pipeline.train.session_shift import NOISE_SCALES, session_calibration_priors

    curves = [(5.0, -6.0), (-4.0, 7.0), (6.0, 5.0), (-5.0, -7.0), (3.0, 6.0)]
    shows = {f"loso-s{i}": _curved_session(a, b, 15.0, None) for i, (a, b) in enumerate(curves)}
    priors = session_calibration_priors(shows, T, intervals=False)
    assert priors is not None
    assert priors["all"].noise_scale == {"camera": min(NOISE_SCALES)}
    assert priors["all"].noise_sd("camera") == pytest.approx(
        min(NOISE_SCALES) * priors["all"].bin_noise_sd
    )
    assert priors["all"].noise_sd("none") == pytest.approx(priors["all"].bin_noise_sd)
    misleads = {
        f"loso-s{i}": _curved_session(a, b, 15.0, (-a, -b)) for i, (a, b) in enumerate(curves)
    }
    priors = session_calibration_priors(misleads, T, intervals=False)
    assert priors is not None and priors["all"].noise_scale == {}
    # Too few sessions to choose (each needs a prior from two others): as measured.
    three = dict(list(shows.items())[:2])
    assert session_calibration_priors(three, T, intervals=False)["all"].noise_scale == {}
