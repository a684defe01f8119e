"""The training-run format: a fitted network saved without pickle predicts the same."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.runs import RunError, load_model, read_run, save_model, write_json
from pipeline.train.brnn import BayesianRegularizedMLP
from rig.estimator.mlp import mlp_predict_numpy

pytestmark = pytest.mark.numerics


def test_saved_network_reloads_and_predicts_identically(tmp_path) -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, (120, 3))
    y = np.sin(x[:, 0]) + 0.5 * x[:, 1] * x[:, 2] + 0.01 * rng.normal(size=120)
    model = BayesianRegularizedMLP(hidden_units=4, n_restarts=2, epochs=60, random_state=0)
    model.fit(x, y)
    save_model(tmp_path / "folds" / "random", "theta_total_deg", model, ["a", "b", "c"])
    params, record = load_model(tmp_path / "folds" / "random", "theta_total_deg")
    mean, std = model.predict(x, return_std=True)
    m2, s2 = mlp_predict_numpy(x, params, return_std=True)
    np.testing.assert_allclose(m2, mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s2, std, rtol=0, atol=1e-9)
    assert record["features"] == ["a", "b", "c"] and record["gamma"] == pytest.approx(model.gamma_)
    with pytest.raises(RunError, match="no trained network for target 'force_n'"):
        load_model(tmp_path / "folds" / "random", "force_n")


def test_run_json_schema_version_is_checked(tmp_path) -> None:
    write_json(tmp_path / "run.json", {"schema_version": 99})
    with pytest.raises(RunError, match="schema_version 99"):
        read_run(tmp_path)
    with pytest.raises(RunError, match="missing"):
        read_run(tmp_path / "nope")
