"""The intervals on an unseen session: sized on the other sessions for 95 % of their rows pooled,
and growing with flexion where the sessions' error curves do."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.evaluate.metrics import Z95
from pipeline.train.session_shift import (
    new_session_scores,
    scale_for_coverage,
    session_calibration_priors,
    shift_for_coverage,
)
from rig.estimator.session_calibration import INTERVAL_MODES, ROUTINE_PHASES

pytestmark = pytest.mark.numerics

T = "theta_total_deg"
N_SESSIONS = 12


def _session(rng: np.random.Generator, name: str) -> pd.DataFrame:
    """One mounting: a rest, a slow ramp and later rows, the deployed estimate ``m`` off by a
    session curve that is zero at rest and grows with flexion (its slope drawn per session),
    a loading loop, and noise."""
    slope, loop = rng.normal(0.0, 0.08), rng.normal(0.0, 0.5)
    m_rest = np.abs(rng.normal(0.0, 0.3, 40))
    ramp = np.concatenate([np.linspace(0.0, 100.0, 100), np.linspace(100.0, 0.0, 100)])
    later = rng.uniform(0.0, 100.0, 600)
    m = np.concatenate([m_rest, ramp, later])
    direction = np.concatenate(
        [np.zeros(40), np.repeat([1.0, -1.0], 100), rng.choice([-1.0, 1.0], 600)]
    )
    truth = m + slope * m + loop * direction + rng.normal(0.0, 0.5, m.size)
    truth[:40] = 0.0  # every joint against its stop
    phase = [ROUTINE_PHASES[0]] * 40 + [ROUTINE_PHASES[1]] * 200 + ["random[2]"] * 600
    return pd.DataFrame({
        "session": name, "phase": phase, "direction": direction, "label_ok": True,
        T: truth + rng.normal(0.0, 0.2, m.size), f"true_{T}": truth,
        f"pred_{T}": m, f"std_{T}": np.full(m.size, 0.2),
    })  # fmt: skip


@pytest.fixture(scope="module")
def sessions() -> dict[str, tuple[pd.DataFrame, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(7)
    out = {}
    for k in range(N_SESSIONS):
        p = _session(rng, f"s{k}")
        out[f"loso-s{k}"] = (p, p[f"pred_{T}"].to_numpy(), p[f"std_{T}"].to_numpy())
    return out


def test_the_scale_covers_the_pooled_rows_not_the_worst_session() -> None:
    rng = np.random.default_rng(3)
    # Two calm sessions and a wild one: pooled, the wild one is under-covered.
    errors = [rng.normal(0.0, sd, 2000) for sd in (1.0, 1.0, 4.0)]
    e = np.concatenate(errors)
    lam = scale_for_coverage(e, np.zeros(e.size), np.ones(e.size))
    assert np.mean(np.abs(e) <= Z95 * lam) == pytest.approx(0.95, abs=1e-3)
    assert np.mean(np.abs(errors[2]) <= Z95 * lam) < 0.9
    # The worst session's need (the rule for a constant shift) is far wider.
    frames = [pd.DataFrame({"y": 0.0, "pred_y": x, "std_y": 0.0}) for x in errors]
    assert shift_for_coverage(frames, "y", 1.0) > 1.25 * lam


def test_unseen_sessions_are_covered_95_percent_in_every_mode(sessions) -> None:
    priors = session_calibration_priors(sessions, T)
    assert priors is not None and set(priors) == {*sessions, "all"}
    # The shift a prior without intervals would use: the worst other session's need.
    shifts = {
        n: shift_for_coverage([p for m, (p, _, _) in sessions.items() if m != n], T, 1.0)
        for n in sessions
    }
    scores = new_session_scores(sessions, T, priors, shifts)
    for mode in INTERVAL_MODES:
        n = np.array([scores[s][mode]["n"] for s in sessions], float)
        cov = np.array([scores[s][mode]["coverage"] for s in sessions])
        pooled = float(np.sum(n * cov) / n.sum())
        # Each session is held out of its own prior: this is coverage on sessions never seen.
        assert 0.92 <= pooled <= 0.98, (mode, pooled, cov)
    # After the camera routine the curve is known: errors shrink, and so does the interval.
    fig = {m: np.mean([scores[s][m]["rmse_truth"] for s in sessions]) for m in INTERVAL_MODES}
    assert fig["camera"] < 0.3 * fig["uncalibrated"]


def test_the_uncalibrated_interval_grows_with_flexion(sessions) -> None:
    prior = session_calibration_priors(sessions, T)["all"]
    interval = prior.predictive()
    assert interval is not None and interval.labels == "uncalibrated"
    _, std = interval.apply(np.array([2.0, 50.0, 95.0]), 0.2, 1.0)
    # The sessions agree at rest and part with flexion (slope sd 0.08: 8 deg sd at 100 deg).
    assert std[0] < 0.4 * std[2] and std[0] < std[1] < std[2]
