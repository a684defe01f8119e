"""Prediction with a trained Bayesian-regularised MLP in numpy alone, and its parameter file.

:meth:`pipeline.brnn.BayesianRegularizedMLP.to_params` returns the arrays that fully determine
a network's mean and MacKay predictive std; :func:`mlp_predict_numpy` evaluates them here, in
``rig/``, so the live estimator runs without torch. :func:`save_params` and :func:`load_params`
store them as ``.npz`` that loads with ``allow_pickle=False`` (no code runs when a model loads).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

#: Keys of a parameter dict (:meth:`BayesianRegularizedMLP.to_params`).
PARAM_KEYS = (
    "hidden_units",
    "multi_output",
    "W1",
    "b1",
    "W2",
    "b2",
    "beta",
    "covariance",
    "x_min",
    "x_max",
    "y_min",
    "y_max",
)


def save_params(path: str | os.PathLike[str], params: dict[str, Any]) -> Path:
    """Write a parameter dict as an uncompressed ``.npz`` of plain float/int/bool arrays."""
    missing = [k for k in PARAM_KEYS if k not in params]
    if missing:
        raise ValueError(f"{path}: parameter dict lacks {missing}")
    path = Path(path)
    arrays = {k: np.asarray(params[k]) for k in PARAM_KEYS}
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


def load_params(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a parameter file written by :func:`save_params` (never unpickles).

    Raises
    ------
    ValueError
        Naming the file and the missing or malformed array.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable parameter file ({exc})") from exc
    missing = [k for k in PARAM_KEYS if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing arrays {missing}")
    params: dict[str, Any] = {k: arrays[k].astype(np.float64) for k in PARAM_KEYS[2:]}
    params["hidden_units"] = int(arrays["hidden_units"])
    params["multi_output"] = bool(arrays["multi_output"])
    return params


def mlp_predict_numpy(
    x: np.ndarray, params: dict[str, Any], return_std: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Predict with a parameter dict from :meth:`BayesianRegularizedMLP.to_params`.

    Pure numpy, so a live estimator can run without torch.

    Parameters
    ----------
    x : array of shape (n_samples, n_features)
        Raw (unscaled) inputs.
    params : dict
        Output of :meth:`BayesianRegularizedMLP.to_params`.
    return_std : bool, default=False
        Also return the predictive standard deviation.

    Returns
    -------
    mean : ndarray of shape (n_samples,) or (n_samples, n_outputs)
    std : ndarray of the same shape, only if ``return_std``
    """
    x = np.asarray(x, dtype=np.float64)
    x_min, x_max = params["x_min"], params["x_max"]
    xs = 2.0 * (x - x_min) / (x_max - x_min) - 1.0
    h = int(params["hidden_units"])
    n = xs.shape[0]
    means, stds = [], []
    for k in range(len(params["b2"])):
        w1, b1, w2, b2 = params["W1"][k], params["b1"][k], params["W2"][k], params["b2"][k]
        if h == 0:
            out = xs @ w2 + b2
            grad = np.hstack([xs, np.ones((n, 1))])
        else:
            act = np.tanh(xs @ w1.T + b1)
            out = act @ w2 + b2
            delta = w2 * (1.0 - act * act)
            d_w1 = (delta[:, :, None] * xs[:, None, :]).reshape(n, -1)
            grad = np.hstack([d_w1, delta, act, np.ones((n, 1))])
        half_range = 0.5 * (params["y_max"][k] - params["y_min"][k])
        means.append((out + 1.0) * half_range + params["y_min"][k])
        if return_std:
            var = 0.5 / params["beta"][k] + np.einsum(
                "np,pq,nq->n", grad, params["covariance"][k], grad
            )
            stds.append(np.sqrt(var) * half_range)
    mean = np.stack(means, axis=1)
    std = np.stack(stds, axis=1) if return_std else None
    if not params["multi_output"]:
        mean = mean[:, 0]
        std = std[:, 0] if std is not None else None
    return (mean, std) if return_std else mean
