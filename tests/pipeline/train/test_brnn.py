"""BayesianRegularizedMLP (MATLAB trainbr, docs/design.md §6): the fit, its numbers and
scikit-learn's estimator checks."""

from __future__ import annotations

import logging
import math
import os
import pickle

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.exceptions import NotFittedError
from sklearn.linear_model import BayesianRidge
from sklearn.utils.estimator_checks import parametrize_with_checks

from pipeline.train.brnn import (
    STOP_EPOCHS,
    STOP_MIN_GRAD,
    STOP_MU_MAX,
    BayesianRegularizedMLP,
    mlp_predict_numpy,
    n_parameters,
    nguyen_widrow_init,
    train_br_batch,
)

NOISE = 0.1


pytestmark = pytest.mark.numerics


@pytest.fixture(scope="module", autouse=True)
def _one_torch_thread():
    # The machine is shared with other test runs; with 2 cores, 2 intra-op threads under
    # contention made small fits 3-6x slower than 1 thread. CI's second pass sets
    # OMP_NUM_THREADS=2 to show the results do not depend on it. Restored after this module.
    previous = torch.get_num_threads()
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    yield
    torch.set_num_threads(previous)


def sines(x: np.ndarray) -> np.ndarray:
    """Smooth 3-input test function (range about [-2.5, 2.5])."""
    return np.sin(x[:, 0]) + np.sin(1.5 * x[:, 1]) + 0.5 * np.sin(2.0 * x[:, 2])


def make_data(n: int, seed: int, noise: float = NOISE) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2.0, 2.0, size=(n, 3))
    return x, sines(x) + noise * rng.normal(size=n)


@pytest.fixture(scope="module")
def fitted() -> tuple[BayesianRegularizedMLP, np.ndarray, np.ndarray]:
    x, y = make_data(800, seed=1)
    model = BayesianRegularizedMLP(hidden_units=8, n_restarts=3, epochs=200, random_state=0)
    return model.fit(x, y), x, y


# ----------------------------------------------------------------------------- accuracy
def test_fits_smooth_function_with_fewer_effective_parameters(fitted):
    model, _, _ = fitted
    x_test, _ = make_data(2000, seed=2)
    rmse = np.sqrt(np.mean((model.predict(x_test) - sines(x_test)) ** 2))
    value_range = np.ptp(sines(x_test))
    # Noise-free error far below both the function range and the noise level.
    assert rmse < 0.01 * value_range
    assert rmse < 0.5 * NOISE
    assert model.n_parameters_ == n_parameters(3, 8) == 41
    assert 1.0 < model.gamma_ < model.n_parameters_
    assert model.alpha_ > 0 and model.beta_ > 0
    assert model.stop_reason_ in {STOP_EPOCHS, STOP_MIN_GRAD, STOP_MU_MAX}
    assert 0 < model.n_iter_ <= 200


def test_beta_recovers_noise_variance(fitted):
    model, _, _ = fitted
    # Noise variance in scaled target units is 1/(2 beta); the true value is sigma^2 scaled.
    true_scaled = NOISE**2 * (2.0 / (model.y_max_ - model.y_min_)) ** 2
    assert 0.5 / model.beta_ == pytest.approx(true_scaled, rel=0.2)


def test_fixed_point_identity_f_equals_half_n(fitted):
    # At the evidence fixed point beta E_D + alpha E_W = (N - gamma)/2 + gamma/2 = N/2.
    model, x, _ = fitted
    best = model.restarts_[model.best_restart_]
    assert best["F"] == pytest.approx(len(x) / 2, rel=1e-6)


def test_best_restart_has_highest_log_evidence(fitted):
    model, _, _ = fitted
    evidences = [r["log_evidence"] for r in model.restarts_]
    assert len(model.restarts_) == 3
    assert model.best_restart_ == int(np.argmax(evidences))
    assert model.log_evidence_ == max(evidences)
    assert [r["selected"] for r in model.restarts_].count(True) == 1
    for record in model.restarts_:
        assert set(record) >= {"F", "gamma", "alpha", "beta", "log_evidence", "epochs"}
        assert record["stop_reason"] in {STOP_EPOCHS, STOP_MIN_GRAD, STOP_MU_MAX}


# ---------------------------------------------------------------------- uncertainty
def test_std_larger_far_from_data(fitted):
    model, _, _ = fitted
    rng = np.random.default_rng(3)
    inside = rng.uniform(-1.5, 1.5, size=(200, 3))
    outside = rng.uniform(4.0, 6.0, size=(200, 3))
    _, std_in = model.predict(inside, return_std=True)
    _, std_out = model.predict(outside, return_std=True)
    assert np.all(std_in > 0)
    assert np.median(std_out) > 3 * np.median(std_in)
    # Inside the data the std is dominated by the noise level.
    assert np.median(std_in) == pytest.approx(NOISE, rel=0.3)


def test_interval_coverage_on_held_out_noisy_data(fitted):
    model, _, _ = fitted
    x_test, y_test = make_data(3000, seed=4)
    mean, std = model.predict(x_test, return_std=True)
    coverage = np.mean(np.abs(y_test - mean) <= 1.96 * std)
    assert 0.9 <= coverage <= 0.99


# ------------------------------------------------------------------------- batching
def test_batched_restarts_equal_individual_runs():
    x, y = make_data(300, seed=5)
    xs = 2 * (x - x.min(0)) / np.ptp(x, axis=0) - 1
    ys = 2 * (y - y.min()) / np.ptp(y) - 1
    h, batch = 5, 3
    rng = np.random.RandomState(7)
    theta0 = np.stack([nguyen_widrow_init(3, h, rng) for _ in range(batch)])
    kwargs = {"epochs": 60}
    together = train_br_batch(xs, np.tile(ys, (batch, 1)), theta0, h, **kwargs)
    for b in range(batch):
        alone = train_br_batch(xs, ys[None, :], theta0[b : b + 1], h, **kwargs)
        np.testing.assert_allclose(together["theta"][b], alone["theta"][0], rtol=1e-8, atol=1e-10)
        for key in ("alpha", "beta", "gamma", "F", "log_evidence", "mu"):
            np.testing.assert_allclose(together[key][b], alone[key][0], rtol=1e-8, err_msg=key)
        assert together["n_iter"][b] == alone["n_iter"][0]
        assert together["stop_reason"][b] == alone["stop_reason"][0]
    # The restarts really are different problems.
    assert np.ptp(together["log_evidence"]) > 0


def test_estimator_restarts_match_individual_runs():
    x, y = make_data(300, seed=6)
    model = BayesianRegularizedMLP(hidden_units=4, n_restarts=3, epochs=40, random_state=11)
    model.fit(x, y)
    xs = 2 * (x - x.min(0)) / np.ptp(x, axis=0) - 1
    ys = 2 * (y - y.min()) / np.ptp(y) - 1
    rng = np.random.RandomState(11)
    for record in model.restarts_:
        theta0 = nguyen_widrow_init(3, 4, rng)[None, :]
        alone = train_br_batch(xs, ys[None, :], theta0, 4, epochs=40)
        assert record["log_evidence"] == pytest.approx(alone["log_evidence"][0], rel=1e-8)
        assert record["gamma"] == pytest.approx(alone["gamma"][0], rel=1e-8)


def test_same_random_state_gives_identical_predictions():
    x, y = make_data(200, seed=8)
    x_test, _ = make_data(50, seed=9)
    params = {"hidden_units": 4, "n_restarts": 2, "epochs": 30}
    a = BayesianRegularizedMLP(**params, random_state=3).fit(x, y).predict(x_test)
    b = BayesianRegularizedMLP(**params, random_state=3).fit(x, y).predict(x_test)
    c = BayesianRegularizedMLP(**params, random_state=4).fit(x, y).predict(x_test)
    np.testing.assert_array_equal(a, b)  # the same computation twice: bit for bit
    assert not np.allclose(a, c)


# ---------------------------------------------------------------- linear = BayesianRidge
def _linear_problem() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(10)
    x = rng.uniform(-3.0, 5.0, size=(150, 4))
    y = x @ np.array([0.5, -1.0, 0.0, 2.0]) + 0.3 + 0.8 * rng.normal(size=150)
    xs = 2 * (x - x.min(0)) / np.ptp(x, axis=0) - 1
    ys = 2 * (y - y.min()) / np.ptp(y) - 1
    return x, y, xs, ys


def test_linear_model_matches_bayesian_ridge_fixed_point():
    x, y, xs, ys = _linear_problem()
    model = BayesianRegularizedMLP(hidden_units=0, n_restarts=1, epochs=5000, random_state=0)
    model.fit(x, y)
    design = np.hstack([xs, np.ones((len(xs), 1))])
    ridge = BayesianRidge(
        fit_intercept=False,
        max_iter=100_000,
        tol=1e-14,
        alpha_1=0.0,
        alpha_2=0.0,
        lambda_1=0.0,
        lambda_2=0.0,
    ).fit(design, ys)
    # BayesianRidge's alpha_ (noise precision) is 2 beta here, lambda_ is 2 alpha.
    assert 2 * model.beta_ == pytest.approx(ridge.alpha_, rel=1e-6)
    assert 2 * model.alpha_ == pytest.approx(ridge.lambda_, rel=1e-6)
    eig = np.linalg.eigvalsh(design.T @ design)
    gamma_ridge = np.sum(ridge.alpha_ * eig / (ridge.lambda_ + ridge.alpha_ * eig))
    assert model.gamma_ == pytest.approx(gamma_ridge, rel=1e-6)
    np.testing.assert_allclose(np.append(model.W2_, model.b2_), ridge.coef_, rtol=1e-6)
    assert model.W1_.shape == (0, 4)
    # Predictive std (scaled space) matches BayesianRidge's return_std.
    _, std = model.predict(x[:20], return_std=True)
    _, std_ridge = ridge.predict(design[:20], return_std=True)
    np.testing.assert_allclose(std / (0.5 * np.ptp(y)), std_ridge, rtol=1e-6)


def test_linear_log_evidence_is_exact_marginal_likelihood():
    x, _, xs, ys = _linear_problem()
    model = BayesianRegularizedMLP(hidden_units=0, n_restarts=1, epochs=200, random_state=0)
    model.fit(x, _)
    design = np.hstack([xs, np.ones((len(xs), 1))])
    # y ~ N(0, I/(2 beta) + Phi Phi' / (2 alpha)) for noise var 1/(2beta), prior 1/(2alpha).
    cov = np.eye(len(ys)) / (2 * model.beta_) + design @ design.T / (2 * model.alpha_)
    _, logdet = np.linalg.slogdet(cov)
    exact = -0.5 * (ys @ np.linalg.solve(cov, ys) + logdet + len(ys) * math.log(2 * math.pi))
    assert model.log_evidence_ == pytest.approx(exact, rel=1e-9)


# ------------------------------------------------------------------- numpy predictions
def test_numpy_params_reproduce_predictions(fitted):
    model, _, _ = fitted
    x_test, _ = make_data(500, seed=12)
    mean, std = model.predict(x_test, return_std=True)
    params = model.to_params()
    assert all(
        isinstance(v, np.ndarray) and v.dtype == np.float64
        for k, v in params.items()
        if k not in {"hidden_units", "multi_output"}
    )
    mean_np, std_np = mlp_predict_numpy(x_test, params, return_std=True)
    np.testing.assert_allclose(mean_np, mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(std_np, std, rtol=0, atol=1e-9)
    np.testing.assert_allclose(mlp_predict_numpy(x_test, params), mean, rtol=0, atol=1e-9)
    # Prediction survives pickling bit for bit.
    clone = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(clone.predict(x_test), model.predict(x_test))


def test_mean_only_path_equals_mean_with_std(fitted):
    model, _, _ = fitted
    x_test, _ = make_data(100, seed=27)
    # The two paths run different BLAS calls (the std path also forms the Jacobian), so their
    # sums may round differently in the last bits: equal to well below any figure we report.
    np.testing.assert_allclose(
        model.predict(x_test), model.predict(x_test, True)[0], rtol=1e-12, atol=1e-12
    )


def test_n_threads_is_scoped_to_fit_and_predict():
    x, y = make_data(100, seed=28)
    before = torch.get_num_threads()
    seen = []
    model = BayesianRegularizedMLP(
        hidden_units=2,
        n_restarts=1,
        epochs=3,
        n_threads=2,
        callback=lambda *_: seen.append(torch.get_num_threads()),
    )
    model.fit(x, y).predict(x)
    assert seen and set(seen) == {2}
    assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="n_threads"):
        BayesianRegularizedMLP(n_threads=0).fit(x, y)


# ------------------------------------------------------------------------ multi-output
def test_multi_output_fits_independent_networks():
    x, y0 = make_data(400, seed=13)
    rng = np.random.default_rng(14)
    y1 = 10.0 * np.tanh(x[:, 0] - 0.5 * x[:, 2]) + 5.0 + rng.normal(scale=0.5, size=len(x))
    y = np.column_stack([y0, y1])
    params = {"hidden_units": 6, "n_restarts": 2, "epochs": 80, "random_state": 5}
    model = BayesianRegularizedMLP(**params).fit(x, y)
    x_test, _ = make_data(300, seed=15)
    mean, std = model.predict(x_test, return_std=True)
    assert mean.shape == std.shape == (300, 2)
    assert model.alpha_.shape == model.beta_.shape == model.gamma_.shape == (2,)
    assert model.W1_.shape == (2, 6, 3) and model.covariance_.shape == (2, 31, 31)
    assert len(model.restarts_) == 2 and all(len(r) == 2 for r in model.restarts_)
    assert len(model.stop_reason_) == 2 and model.n_iter_.shape == (2,)
    # Column 0 uses the first n_restarts initialisations of the thesis: identical to a
    # single-output fit of that column, so the outputs really are trained independently.
    single = BayesianRegularizedMLP(**params).fit(x, y0)
    np.testing.assert_allclose(mean[:, 0], single.predict(x_test), rtol=1e-8, atol=1e-10)
    assert model.gamma_[0] == pytest.approx(single.gamma_, rel=1e-8)
    # Both columns are learnt; noise std recovered per column in target units.
    truth1 = 10.0 * np.tanh(x_test[:, 0] - 0.5 * x_test[:, 2]) + 5.0
    assert np.sqrt(np.mean((mean[:, 1] - truth1) ** 2)) < 0.5
    assert np.median(std[:, 1]) == pytest.approx(0.5, rel=0.35)
    np.testing.assert_allclose(
        mlp_predict_numpy(x_test, model.to_params(), return_std=True)[1], std, atol=1e-9
    )
    # A 2-D y with one column keeps the 2-D shape.
    assert BayesianRegularizedMLP(**params).fit(x, y[:, :1]).predict(x_test).shape == (300, 1)


# -------------------------------------------------------------------------- progress
def test_callback_and_verbose_report_progress(caplog):
    x, y = make_data(200, seed=16)
    calls = []
    model = BayesianRegularizedMLP(
        hidden_units=3,
        n_restarts=2,
        epochs=10,
        random_state=0,
        verbose=True,
        callback=lambda *args: calls.append(args),
    )
    with caplog.at_level(logging.INFO, logger="pipeline.train.brnn"):
        model.fit(x, y)
    assert [c[0] for c in calls] == list(range(len(calls)))
    assert len(calls) >= 2
    _, f_val, gamma, mu = calls[-1]
    assert all(isinstance(v, float) for v in (f_val, gamma, mu))
    assert 0 < gamma <= n_parameters(3, 3)
    assert any("epoch 0" in rec.getMessage() for rec in caplog.records)


# ---------------------------------------------------------------------------- errors
def test_nan_in_x_names_row_and_column():
    x, y = make_data(100, seed=17)
    x[7, 2] = np.nan
    x[9, 0] = np.inf
    with pytest.raises(ValueError, match=r"X contains NaN or inf.*row 7, column 2"):
        BayesianRegularizedMLP(hidden_units=2).fit(x, y)


def test_inf_in_y_names_row_and_column():
    x, y = make_data(100, seed=18)
    y[4] = -np.inf
    with pytest.raises(ValueError, match=r"y contains NaN or inf.*row 4, column 0"):
        BayesianRegularizedMLP(hidden_units=2).fit(x, y)
    y2 = np.column_stack([np.abs(y), y])
    y2[4, 0] = 1.0
    with pytest.raises(ValueError, match=r"row 4, column 1"):
        BayesianRegularizedMLP(hidden_units=2).fit(x, y2)


def test_nan_at_predict_time(fitted):
    model, _, _ = fitted
    x_test, _ = make_data(5, seed=19)
    x_test[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"row 3, column 1"):
        model.predict(x_test)


def test_constant_input_column_names_column():
    x, y = make_data(100, seed=20)
    x[:, 1] = 4.2
    with pytest.raises(ValueError, match=r"input column 1 of X is constant"):
        BayesianRegularizedMLP(hidden_units=2).fit(x, y)


def test_constant_target_column():
    x, _ = make_data(100, seed=21)
    with pytest.raises(ValueError, match=r"target column 0 of y is constant"):
        BayesianRegularizedMLP(hidden_units=2).fit(x, np.ones(100))


def test_fewer_rows_than_parameters_says_both_numbers():
    x, y = make_data(40, seed=22)
    # 3 inputs, 10 hidden units: 10*4 + 10 + 1 = 51 parameters.
    with pytest.raises(ValueError, match=r"40 rows.*51 parameters"):
        BayesianRegularizedMLP(hidden_units=10).fit(x, y)


def test_mismatched_lengths():
    x, y = make_data(100, seed=23)
    with pytest.raises(ValueError, match="inconsistent numbers of samples"):
        BayesianRegularizedMLP(hidden_units=2).fit(x, y[:-1])


def test_predict_before_fit():
    with pytest.raises(NotFittedError):
        BayesianRegularizedMLP().predict(np.zeros((3, 3)))
    with pytest.raises(NotFittedError):
        BayesianRegularizedMLP().to_params()


@pytest.mark.parametrize(
    "bad",
    [
        {"hidden_units": -1},
        {"hidden_units": 2.5},
        {"n_restarts": 0},
        {"mu": 0.0},
        {"mu_dec": 1.5},
        {"mu_inc": 0.5},
        {"callback": 3},
    ],
)
def test_bad_hyperparameters(bad):
    x, y = make_data(100, seed=24)
    with pytest.raises(ValueError):
        BayesianRegularizedMLP(**bad).fit(x, y)


# ----------------------------------------------------------------- property: invariance
@settings(max_examples=5, deadline=None)
@given(
    scale=st.floats(0.01, 100.0),
    shift=st.floats(-100.0, 100.0),
    y_scale=st.floats(0.01, 100.0),
    y_shift=st.floats(-1000.0, 1000.0),
)
def test_affine_invariance_of_inputs_and_targets(scale, shift, y_scale, y_shift):
    # mapminmax makes training invariant to positive affine maps of every column, so
    # predictions must transform with the targets (up to rounding in the scaling).
    x, y = make_data(120, seed=25)
    x_test, _ = make_data(30, seed=26)
    params = {"hidden_units": 3, "n_restarts": 2, "epochs": 15, "random_state": 1}
    base_mean, base_std = BayesianRegularizedMLP(**params).fit(x, y).predict(x_test, True)
    model = BayesianRegularizedMLP(**params).fit(x * scale + shift, y * y_scale + y_shift)
    mean, std = model.predict(x_test * scale + shift, return_std=True)
    np.testing.assert_allclose((mean - y_shift) / y_scale, base_mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(std / y_scale, base_std, rtol=1e-5)


def test_jacobian_matches_autograd():
    from pipeline.train.brnn import _forward, _forward_jacobian

    rng = np.random.RandomState(0)
    x = torch.as_tensor(rng.uniform(-1, 1, size=(7, 3)))
    for h in (0, 1, 4):
        theta = torch.as_tensor(np.stack([nguyen_widrow_init(3, h, rng) for _ in range(2)]))
        _, jac = _forward_jacobian(theta, x, h)
        for b in range(2):
            auto = torch.autograd.functional.jacobian(
                lambda t, h=h: _forward(t[None, :], x, h)[0], theta[b]
            )
            # Analytic vs autograd: the same derivative by other operations, so to rounding.
            torch.testing.assert_close(jac[b], auto, rtol=1e-10, atol=1e-12)


def test_nguyen_widrow_layout():
    rng = np.random.RandomState(0)
    theta = nguyen_widrow_init(3, 6, rng)
    assert theta.shape == (n_parameters(3, 6),)
    w1 = theta[:18].reshape(6, 3)
    # Row norms are 2 * 0.7 * h^(1/d) (initnw magnitude, stretched to tansig's [-2, 2]).
    np.testing.assert_allclose(np.linalg.norm(w1, axis=1), 1.4 * 6 ** (1 / 3))
    b1 = theta[18:24]
    np.testing.assert_allclose(np.abs(b1), 1.4 * 6 ** (1 / 3) * np.abs(np.linspace(-1, 1, 6)))
    assert np.all(np.abs(theta[24:]) <= 1.0)


# --------------------------------------------------------------------- sklearn checks
# scikit-learn's estimator checks run on two small instances, not on the defaults: the checks fit
# on 10-56 rows, fewer than the default network's 61-181 parameters, and fit() refuses
# n_samples < n_parameters by design. epochs=30 keeps them fast; no check depends on
# convergence. The expected failures are that same refusal on the hidden_units=2 instance; the
# linear instance (hidden_units=0) passes them, so the NaN/inf, multi-output and
# no-decision-function behaviour is still checked. scikit-learn skips check_array_api_input
# unless SCIPY_ARRAY_API=1.
_XFAIL_SMALL_DATA = "sklearn's check data has fewer rows than the network has parameters"


def _expected_failed_checks(estimator):
    if estimator.hidden_units == 0:
        return {}
    return {
        "check_estimators_nan_inf": _XFAIL_SMALL_DATA + " (10 rows < 11)",
        "check_regressor_multioutput": _XFAIL_SMALL_DATA + " (11 rows < 25)",
        "check_regressors_no_decision_function": _XFAIL_SMALL_DATA + " (10 rows < 13)",
    }


@parametrize_with_checks(
    [
        BayesianRegularizedMLP(hidden_units=2, n_restarts=2, epochs=30),
        BayesianRegularizedMLP(hidden_units=0, n_restarts=2, epochs=30),
    ],
    expected_failed_checks=_expected_failed_checks,
)
def test_sklearn_compatible_estimator(estimator, check):
    check(estimator)


def test_tanh_workspace_equals_the_plain_jacobian():
    from pipeline.train.brnn import _forward, _forward_jacobian, _TanhWorkspace

    rng = np.random.RandomState(2)
    # Row counts below, at and above one block, and one that splits into unequal blocks.
    for d, h, n, block_rows in ((1, 1, 64, 2048), (3, 4, 64, 16), (7, 8, 101, 25)):
        x = torch.as_tensor(rng.uniform(-1, 1, size=(n, d)))
        theta = torch.as_tensor(np.stack([nguyen_widrow_init(d, h, rng) for _ in range(3)]))
        t = torch.as_tensor(rng.uniform(-1, 1, size=(3, n)))
        out, jac = _forward_jacobian(theta, x, h)
        want_jtj = torch.einsum("bnp,bnq->bpq", jac, jac)
        want_jte = torch.einsum("bnp,bn->bp", jac, out - t)
        want_ed = ((_forward(theta, x, h) - t) ** 2).sum(dim=1)
        work = _TanhWorkspace(x.numpy(), t.numpy(), h, block_rows=block_rows)
        theta_np = theta.numpy()
        for b in (2, 0, 1):  # any order: every element has its own slots
            ed = work.trial(b, theta_np[b])
            # sigmoid-folded tanh, other summation order: to rounding.
            assert ed == pytest.approx(float(want_ed[b]), rel=1e-12)
            work.accept(b)
            # A rejected trial at other weights must not touch the accepted state.
            work.trial(b, theta_np[b] + 0.5)
            jtj, jte = work.gram(b, theta_np[b])
            # Other column order, blocked sums, other BLAS call: to rounding.
            np.testing.assert_allclose(jtj, want_jtj[b].numpy(), rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(jte, want_jte[b].numpy(), rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(jtj, jtj.T, rtol=0, atol=1e-12)


def test_batched_trainbr_follows_the_plain_numpy_reference():
    """The benchmark's baseline (benchmarks/lm_reference.py) is the same algorithm."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
    from lm_reference import train_lm_reference

    x, y = make_data(300, seed=12)
    xs = 2 * (x - x.min(0)) / np.ptp(x, 0) - 1
    ys = 2 * (y - y.min()) / np.ptp(y) - 1
    rng = np.random.RandomState(5)
    theta0 = np.stack([nguyen_widrow_init(3, 5, rng) for _ in range(2)])
    batch = train_br_batch(xs, np.repeat(ys[None], 2, 0), theta0, 5, epochs=60)
    for b in range(2):
        ref = train_lm_reference(xs, ys, theta0[b], 5, epochs=60)
        assert ref["n_iter"] == batch["n_iter"][b] and ref["stop_reason"] == batch["stop_reason"][b]
        # The same path: as many LM trial steps (the benchmark's per-epoch study counts them).
        assert ref["n_trials"] == batch["n_trials"][b] > batch["n_iter"][b]
        # Two implementations summing in other orders over 60 epochs: to 1e-8.
        assert ref["E_D"] == pytest.approx(batch["E_D"][b], rel=1e-8)
        assert ref["gamma"] == pytest.approx(batch["gamma"][b], rel=1e-8)
