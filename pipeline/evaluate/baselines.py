"""Baselines the model is measured against, each fitted on exactly the model's training rows.

Every baseline has ``fit(X, y) -> self`` and ``predict(X) -> (mean, std | None)``: ``thesis``
(the dissertation's recipe, ``configs/model/thesis.yaml``), ``linear``, ``kinematics`` (the
nominal geometry inverted, no learning), ``gp`` and ``mlp``. What each is and its settings:
docs/pipeline.md (evaluate).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rig.config import FingerConfig
from rig.features import KinematicPrior

THESIS_FEATURES = ["flexor_mm", "extensor_mm", "intensity_ratio"]
BASELINES = ("thesis", "linear", "kinematics", "gp", "mlp")


def _subsample(n: int, cap: int, seed: int) -> np.ndarray:
    if n <= cap:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, cap, replace=False))


class ThesisRecipe:
    """trainbr with the thesis's settings (``model_cfg``: hidden_units, epochs, mu, ...)."""

    features = THESIS_FEATURES

    def __init__(self, model_cfg: dict[str, Any], seed: int) -> None:
        from pipeline.train.brnn import BayesianRegularizedMLP  # torch: only when fitted

        self.model = BayesianRegularizedMLP(
            hidden_units=int(model_cfg["hidden_units"]),
            n_restarts=int(model_cfg["n_restarts"]),
            epochs=int(model_cfg["epochs"]),
            mu=float(model_cfg["mu"]),
            mu_max=float(model_cfg["mu_max"]),
            min_grad=float(model_cfg["min_grad"]),
            random_state=seed,
            n_threads=1,
        )

    def fit(self, X: np.ndarray, y: np.ndarray) -> ThesisRecipe:
        self.model.fit(X, y)
        return self

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        return self.model.predict(X, return_std=True)


class LinearLeastSquares:
    """``y = X w + b`` by least squares; std is the residual standard deviation."""

    def fit(self, X: np.ndarray, y: np.ndarray) -> LinearLeastSquares:
        A = np.column_stack([X, np.ones(len(X))])
        self.coef_, *_ = np.linalg.lstsq(A, y, rcond=None)
        resid = y - A @ self.coef_
        self.sigma_ = float(np.sqrt(np.sum(resid**2) / max(len(y) - A.shape[1], 1)))
        return self

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        mean = np.column_stack([X, np.ones(len(X))]) @ self.coef_
        return mean, np.full(len(X), self.sigma_)


class KinematicsInverse:
    """Total angle from the two tendon travels through the nominal geometry; no fitting.

    The extensor release ``sum r_i theta_i`` and the flexor take-up (eq. 31) are each inverted
    along ``finger.coupling`` and averaged; joint angles follow by the coupling. This is
    :class:`rig.features.KinematicPrior`, the prior fibercal's angle networks correct, used
    alone. The inputs are ``flexor_mm, extensor_mm``; ``target`` picks the output.
    """

    features = ("flexor_mm", "extensor_mm")

    def __init__(self, finger: FingerConfig, target: str) -> None:
        self.finger = finger
        self.target = target
        self.prior = KinematicPrior(target, finger)

    def fit(self, X: np.ndarray, y: np.ndarray) -> KinematicsInverse:
        return self  # nothing to learn: that is the point of this baseline

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        return self.prior(X[:, 0], X[:, 1]), None


class GaussianProcess:
    """sklearn GP (constant x RBF + white) on standardised inputs, subsampled to ``max_rows``."""

    def __init__(self, max_rows: int, seed: int) -> None:
        self.max_rows, self.seed = max_rows, seed

    def fit(self, X: np.ndarray, y: np.ndarray) -> GaussianProcess:
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

        idx = _subsample(len(X), self.max_rows, self.seed)
        self.n_rows_ = int(idx.size)
        self.mu_, self.sd_ = X.mean(axis=0), X.std(axis=0) + 1e-12
        d = X.shape[1]
        kernel = ConstantKernel(1.0) * RBF(np.ones(d), (1e-2, 1e2)) + WhiteKernel(1e-2, (1e-6, 1))
        self.gp_ = GaussianProcessRegressor(kernel, normalize_y=True, random_state=self.seed)
        import warnings

        from sklearn.exceptions import ConvergenceWarning

        with warnings.catch_warnings():
            # An input the GP finds irrelevant runs its length scale to the bound: that is fine.
            warnings.simplefilter("ignore", ConvergenceWarning)
            self.gp_.fit((X[idx] - self.mu_) / self.sd_, y[idx])
        return self

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        mean, std = self.gp_.predict((X - self.mu_) / self.sd_, return_std=True)
        return mean, std


class CrossValidatedMLP:
    """MLPRegressor whose ``alpha`` is chosen by k-fold CV (inputs and target standardised)."""

    def __init__(
        self, alphas: list[float], hidden_units: int, max_rows: int, cv: int, seed: int
    ) -> None:
        self.alphas, self.hidden_units = list(alphas), hidden_units
        self.max_rows, self.cv, self.seed = max_rows, cv, seed

    def fit(self, X: np.ndarray, y: np.ndarray) -> CrossValidatedMLP:
        from sklearn.model_selection import GridSearchCV
        from sklearn.neural_network import MLPRegressor
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler

        idx = _subsample(len(X), self.max_rows, self.seed)
        self.n_rows_ = int(idx.size)
        self.y_mu_, self.y_sd_ = float(y.mean()), float(y.std() + 1e-12)
        mlp = MLPRegressor(
            hidden_layer_sizes=(self.hidden_units,),
            activation="tanh",
            solver="lbfgs",
            max_iter=300,
            random_state=self.seed,
        )
        search = GridSearchCV(
            make_pipeline(StandardScaler(), mlp),
            {"mlpregressor__alpha": self.alphas},
            cv=self.cv,
            scoring="neg_mean_squared_error",
        )
        import warnings

        from sklearn.exceptions import ConvergenceWarning

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)  # max_iter caps the cost
            search.fit(X[idx], (y[idx] - self.y_mu_) / self.y_sd_)
        self.search_ = search
        self.alpha_ = float(search.best_params_["mlpregressor__alpha"])
        return self

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        return self.search_.predict(X) * self.y_sd_ + self.y_mu_, None


def make_baseline(
    name: str,
    target: str,
    *,
    thesis_model_cfg: dict[str, Any],
    evaluate_cfg: Any,
    finger: FingerConfig,
    seed: int,
) -> Any | None:
    """The baseline ``name`` for ``target``, or None where it does not apply (kinematics: force)."""
    e = evaluate_cfg
    if name == "thesis":
        return ThesisRecipe(thesis_model_cfg, seed)
    if name == "linear":
        return LinearLeastSquares()
    if name == "kinematics":
        return KinematicsInverse(finger, target) if target.startswith("theta_") else None
    if name == "gp":
        return GaussianProcess(e.gp_max_rows, seed)
    if name == "mlp":
        return CrossValidatedMLP(
            e.mlp_alphas, e.mlp_hidden_units, e.mlp_max_rows, e.mlp_cv_folds, seed
        )
    raise ValueError(
        f"evaluate.baselines: unknown baseline {name!r} (known: {', '.join(BASELINES)})"
    )
