"""The scalar fast path's float pieces against the numpy functions they stand for."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.estimator import Estimate
from rig.estimator.scalar_path import ScalarFit, ScalarPrior, fit_spec, native_finish, prior_spec
from rig.estimator.session_calibration import SessionFit, hat_basis
from rig.features import KinematicPrior
from rig.kinematics import tendon_commands_from_total

pytestmark = pytest.mark.numerics


def _fit(rng: np.random.Generator, n_knots: int, n_weights: int | None = None) -> SessionFit:
    """A random session fit: the curve and the loop per knot (``2 K`` weights), or a fit
    written with one loop width (``n_weights = K + 1``)."""
    size = 2 * n_knots if n_weights is None else n_weights
    q = rng.normal(size=(size, size))
    return SessionFit(
        knots=tuple(np.sort(rng.uniform(-10.0, 120.0, n_knots)).tolist()),
        weights=tuple(rng.normal(size=size).tolist()),
        cov=tuple(map(tuple, (q @ q.T / n_knots).tolist())),
        residual_sd=0.4, labels="camera", n_rows=10, n_bins=5,
    )  # fmt: skip


@pytest.mark.parametrize("n_knots", [2, 3, 10])
def test_scalar_fit_is_the_session_fit_on_one_value(n_knots: int) -> None:
    # Python's folded quadratic form against numpy's einsum over the whole design row: the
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


@pytest.mark.parametrize("n_knots", [2, 10])
def test_a_fit_with_one_loop_width_reads_as_the_same_model(n_knots: int) -> None:
    # An adapted artifact written with one direction weight: read as 2 K weights whose loop
    # half-width is that weight at every knot, its estimate and interval are what the one
    # weight gave (the hats sum to one over the knots' range).
    rng = np.random.default_rng(40 + n_knots)
    old = _fit(rng, n_knots, n_weights=n_knots + 1)
    w_old = np.asarray(rng.normal(size=n_knots + 1))
    q = rng.normal(size=(n_knots + 1, n_knots + 1))
    c_old = q @ q.T / n_knots
    fit = SessionFit.from_json({**old.to_json(), "weights": w_old.tolist(), "cov": c_old.tolist()})
    assert len(fit.weights) == 2 * n_knots
    for value in rng.uniform(fit.knots[0] - 5.0, fit.knots[-1] + 5.0, 30):
        for d in (1.0, -1.0, 0.0):
            h = hat_basis(value, fit.knots)[0]
            x = np.append(h, d)  # the one-width design row
            want = (value + x @ w_old, math.sqrt(x @ c_old @ x + 0.4**2 + 0.25))
            assert fit.apply(float(value), 0.5, d) == pytest.approx(want, rel=1e-12)
    with pytest.raises(ValueError, match="weights"):
        SessionFit(**{**old.to_json(), "weights": (0.0,) * 5, "cov": ((0.0,) * 5,) * 5})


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


# The compiled last step (rig.estimator._native.Finish) against the Python pieces it stands for: the
# same arithmetic in the same order, so to rounding (rel 1e-12).


@pytest.mark.parametrize("stretch", [False, True])
@pytest.mark.parametrize("target", ["theta_total_deg", "theta_dip_deg", "theta_pip_deg",
                                    "theta_mcp_deg"])  # fmt: skip
def test_the_compiled_prior_is_the_scalar_prior(target: str, stretch: bool) -> None:
    prior = KinematicPrior(target, stretch=stretch)
    where = [4, 0, 2, 5][: len(prior.inputs)]
    scalar = ScalarPrior(prior, where)
    joint = scalar.joint
    finish = native_finish(
        None,
        Estimate,
        [prior_spec(scalar, joint is not None)],
        [(-1, 0 if joint is None else 1 + joint, 1.0, 0.0, True, 0.0, 0.0, None)],
    )
    assert finish is not None
    rng = np.random.default_rng(11)
    # Inside the tables, on and beyond their ends: joints on their limits take the rounds.
    for f, e in zip(rng.uniform(-5.0, 60.0, 80), rng.uniform(-5.0, 60.0, 80), strict=True):
        row = [0.0] * 6
        stretches = [float(v) for v in rng.uniform(-0.3, 0.5, 2)] if stretch else []
        for pos, v in zip(where, [f, e, *stretches], strict=False):
            row[pos] = float(v)
        got = finish(tuple(row), None, 0.0)
        assert isinstance(got, Estimate) and got.valid and got.reason == ""
        assert got.value == pytest.approx(scalar(tuple(row)), rel=1e-12, abs=1e-12), (f, e)
        assert got.std == 0.0


@pytest.mark.parametrize("n_knots", [2, 10])
def test_the_compiled_last_step_is_the_python_one(n_knots: int) -> None:
    rng = np.random.default_rng(20 + n_knots)
    fit = ScalarFit(_fit(rng, n_knots))
    half, y_min, weight, shift_var = 3.0, -2.0, 0.7, 0.09
    names = ("a", "b", "c")
    specs = [
        (0, -1, half, y_min, True, weight, shift_var, fit_spec(fit)),  # network, weight, fit
        (2, -1, half, y_min, False, 1.0, 0.0, None),  # the network's own estimate
        (-1, -1, half, y_min, True, 0.0, shift_var, fit_spec(fit)),  # nothing but the fit
    ]
    finish = native_finish(names, Estimate, [], specs)
    assert finish is not None
    for _ in range(50):
        nets = (float(rng.uniform(-1, 1)), float(rng.uniform(0, 0.2)),
                float(rng.uniform(-1, 1)), float(rng.uniform(0, 0.2)))  # fmt: skip
        direction = float(rng.choice([-1.0, 0.0, 1.0, 0.4]))
        got = finish((), nets, direction)
        assert list(got) == list(names)
        value = (nets[0] + 1.0) * half + y_min
        std = math.sqrt(nets[1]) * half
        want_a = fit(weight * value, math.sqrt((weight * std) ** 2 + shift_var), direction)
        want_b = ((nets[2] + 1.0) * half + y_min, math.sqrt(nets[3]) * half)
        want_c = fit(0.0, math.sqrt(shift_var), direction)
        for name, want in zip(names, (want_a, want_b, want_c), strict=True):
            assert (got[name].value, got[name].std) == pytest.approx(want, rel=1e-12, abs=1e-12)
    with pytest.raises(TypeError):  # a direction that is no number: the general path's case
        finish((), (0.0, 0.1, 0.0, 0.1), "up")
    with pytest.raises(ValueError, match="reads prior value"):
        native_finish(names[:1], Estimate, [], [(-1, 0, 1.0, 0.0, True, 0.0, 0.0, None)])
