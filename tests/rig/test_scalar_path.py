"""The scalar fast path's float pieces against the numpy functions they stand for."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.features import KinematicPrior
from rig.kinematics import tendon_commands_from_total
from rig.scalar_path import ScalarFit, ScalarPrior
from rig.session_calibration import SessionFit

pytestmark = pytest.mark.numerics


def _fit(rng: np.random.Generator, n_knots: int) -> SessionFit:
    q = rng.normal(size=(n_knots + 1, n_knots + 1))
    return SessionFit(
        knots=tuple(np.sort(rng.uniform(-10.0, 120.0, n_knots)).tolist()),
        weights=tuple(rng.normal(size=n_knots + 1).tolist()),
        cov=tuple(map(tuple, (q @ q.T / n_knots).tolist())),
        residual_sd=0.4, labels="camera", n_rows=10, n_bins=5,
    )  # fmt: skip


@pytest.mark.parametrize("n_knots", [2, 3, 10])
def test_scalar_fit_is_the_session_fit_on_one_value(n_knots: int) -> None:
    # Python's nine-term quadratic form against numpy's einsum over the whole design row: the
    # same sum in another order, so to rounding (rel 1e-12).
    rng = np.random.default_rng(n_knots)
    fit = _fit(rng, n_knots)
    scalar = ScalarFit(fit)
    lo, hi = fit.knots[0], fit.knots[-1]
    values = [*rng.uniform(lo - 30.0, hi + 30.0, 40), lo, hi, *fit.knots, lo - 1e-9]
    for value in values:
        for direction in (1.0, -1.0, 0.0, 0.3, math.nan, math.inf, 1):
            net_std = float(rng.uniform(0.0, 3.0))
            want = fit.apply(float(value), net_std, direction)
            got = scalar(float(value), net_std, direction)
            assert got == pytest.approx(want, rel=1e-12, abs=1e-12), (value, direction)
    with pytest.raises(ValueError, match="two knots"):
        ScalarFit(_fit(rng, 1))


@pytest.mark.parametrize(
    ("target", "stretch"),
    [("theta_total_deg", False), ("theta_total_deg", True), ("theta_pip_deg", True),
     ("theta_mcp_deg", False)],
)  # fmt: skip
def test_scalar_prior_is_the_prior_on_floats(target: str, stretch: bool) -> None:
    prior = KinematicPrior(target, stretch=stretch)
    # The prior's inputs at shuffled places of a longer tuple, as an estimator's inputs hold them.
    where = [4, 0, 2, 5][: len(prior.inputs)]
    scalar = ScalarPrior(prior, where)
    _, f_tab, e_tab = tendon_commands_from_total(np.linspace(0.0, 180.0, 7))
    rng = np.random.default_rng(7)
    # Inside the tables, on their nodes and beyond both ends (clamped).
    travels = [*zip(rng.uniform(-2.0, 40.0, 60), rng.uniform(-2.0, 40.0, 60), strict=True)]
    travels += [*zip(f_tab.tolist(), e_tab.tolist(), strict=True), (-50.0, 500.0)]
    for f, e in travels:
        stretches = [float(v) for v in rng.uniform(-0.3, 0.5, 2)] if stretch else []
        row = [0.0] * 6
        for pos, v in zip(where, [f, e, *stretches], strict=False):
            row[pos] = float(v)
        want = float(prior(f, e, *stretches))
        got = scalar(tuple(row))
        # np.interp and bisect on the same tables: the same arithmetic, to rounding.
        assert got == pytest.approx(want, rel=1e-12, abs=1e-12), (f, e)
