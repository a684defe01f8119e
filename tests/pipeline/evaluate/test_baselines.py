"""Baselines: each does what its name says on data where the answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.config import compose, validate_config
from pipeline.evaluate import thesis_recipe_config
from pipeline.evaluate.baselines import (
    CrossValidatedMLP,
    GaussianProcess,
    KinematicsInverse,
    LinearLeastSquares,
    ThesisRecipe,
    make_baseline,
)
from rig.config import load_rig_config
from rig.kinematics import tendon_commands_from_total

pytestmark = pytest.mark.numerics


def test_kinematics_inverse_recovers_the_total_and_joints_from_nominal_tendon_travel():
    finger = load_rig_config("twin").finger
    totals = np.linspace(0.0, 120.0, 241)
    joints, flexor, extensor = tendon_commands_from_total(totals, finger)
    X = np.column_stack([flexor, extensor])
    total, std = KinematicsInverse(finger, "theta_total_deg").fit(X, totals).predict(X)
    assert std is None
    np.testing.assert_allclose(total, totals, atol=0.05)
    pip, _ = KinematicsInverse(finger, "theta_pip_deg").predict(X)
    np.testing.assert_allclose(pip, joints[:, 1], atol=0.05)


def test_linear_least_squares_is_exact_on_a_plane_and_its_std_is_the_noise():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (2000, 3))
    y = X @ [1.0, -2.0, 0.5] + 3.0
    mean, std = LinearLeastSquares().fit(X, y + 0.1 * rng.standard_normal(2000)).predict(X)
    np.testing.assert_allclose(mean, y, atol=0.02)
    assert std[0] == pytest.approx(0.1, rel=0.05)


def test_gaussian_process_is_fitted_on_a_subsample_and_learns_a_smooth_map():
    rng = np.random.default_rng(1)
    X = rng.uniform(-2, 2, (3000, 2))
    y = np.sin(X[:, 0]) + 0.3 * X[:, 1] ** 2
    gp = GaussianProcess(max_rows=200, seed=0).fit(X, y + 0.01 * rng.standard_normal(3000))
    assert gp.n_rows_ == 200
    mean, std = gp.predict(X[:500])
    assert np.sqrt(np.mean((mean - y[:500]) ** 2)) < 0.05
    assert np.all(std > 0)


def test_mlp_chooses_alpha_from_the_grid_by_cross_validation():
    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, (600, 2))
    y = np.tanh(2 * X[:, 0]) - X[:, 1]
    mlp = CrossValidatedMLP([1e-4, 1e3], hidden_units=8, max_rows=400, cv=2, seed=0).fit(X, y)
    # An enormous penalty flattens the net; cross-validation must reject it.
    assert mlp.alpha_ == 1e-4 and mlp.n_rows_ == 400
    mean, _ = mlp.predict(X)
    assert np.sqrt(np.mean((mean - y) ** 2)) < 0.1


def test_thesis_recipe_is_the_thesis_yaml_recipe():
    recipe = thesis_recipe_config()
    assert recipe["features"] == ["flexor_mm", "extensor_mm", "intensity_ratio"]
    assert recipe["hidden_units"] == 15 and recipe["epochs"] == 1000
    est = ThesisRecipe(recipe, seed=0)
    assert est.model.hidden_units == 15 and est.model.n_restarts == 1
    assert ThesisRecipe.features == recipe["features"]


def test_make_baseline_names_an_unknown_one_and_skips_kinematics_for_force():
    typed = validate_config(compose())
    kw = dict(thesis_model_cfg=thesis_recipe_config(), evaluate_cfg=typed.evaluate,
              finger=typed.rig.finger, seed=0)  # fmt: skip
    assert make_baseline("kinematics", "force_n", **kw) is None
    with pytest.raises(ValueError, match="unknown baseline 'svm'"):
        make_baseline("svm", "theta_total_deg", **kw)
