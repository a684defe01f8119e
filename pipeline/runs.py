"""The training-run format: what ``make train`` writes under ``outputs/<run>/`` (``run.json``,
``folds/<fold>/``) and what ``make evaluate`` and ``make export`` read. The layout, the folds
and the keys of ``run.json``: docs/design.md §9.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from pipeline import files
from pipeline.files import sha256_file, write_json
from rig.estimator.mlp import load_params, save_params

#: ``sha256_file`` and ``write_json`` are re-exported: a run records the SHA-256 of every file it
#: read and writes its records as JSON.
__all__ = [
    "DEPLOY_FOLD",
    "RUN_SCHEMA_VERSION",
    "RunError",
    "fold_dir",
    "load_model",
    "read_json",
    "read_run",
    "save_model",
    "sha256_file",
    "write_json",
]

RUN_SCHEMA_VERSION = 1
DEPLOY_FOLD = "deploy"


class RunError(ValueError):
    """A training run is missing or incomplete; the message names the file."""


def fold_dir(run_dir: str | os.PathLike[str], fold: str) -> Path:
    """``<run_dir>/folds/<fold>``."""
    return Path(run_dir) / "folds" / fold


def read_json(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a JSON file of a run; a missing or malformed one is a :class:`RunError` naming it."""
    return files.read_json(path, RunError)


def save_model(
    fold_path: str | os.PathLike[str],
    target: str,
    model: Any,
    features: list[str],
    record: dict[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Save a fitted :class:`~pipeline.train.brnn.BayesianRegularizedMLP` for one target.

    The JSON record holds the input names, their training ranges and the evidence figures, plus
    whatever ``record`` adds (metrics, row counts).
    """
    fold_path = Path(fold_path)
    fold_path.mkdir(parents=True, exist_ok=True)
    npz = save_params(fold_path / f"{target}.npz", model.to_params())
    info = {
        "target": target,
        "features": list(features),
        "x_min": np.asarray(model.x_min_).tolist(),
        "x_max": np.asarray(model.x_max_).tolist(),
        "y_min": model.y_min_,
        "y_max": model.y_max_,
        "hidden_units": int(model.hidden_units),
        "alpha": model.alpha_,
        "beta": model.beta_,
        "gamma": model.gamma_,
        "n_parameters": int(model.n_parameters_),
        "n_iter": model.n_iter_,
        "log_evidence": model.log_evidence_,
        "stop_reason": model.stop_reason_,
        "restarts": model.restarts_,
        **(record or {}),
    }
    return npz, write_json(fold_path / f"{target}.json", info)


def load_model(fold_path: str | os.PathLike[str], target: str) -> tuple[dict[str, Any], dict]:
    """``(params, record)`` of one target's network in a fold (see :func:`save_model`)."""
    fold_path = Path(fold_path)
    npz = fold_path / f"{target}.npz"
    if not npz.is_file():
        raise RunError(f"{npz}: no trained network for target {target!r}")
    return load_params(npz), read_json(fold_path / f"{target}.json")


def read_run(run_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Read ``run.json`` and check its schema version."""
    info = read_json(Path(run_dir) / "run.json")
    version = info.get("schema_version")
    if version != RUN_SCHEMA_VERSION:
        raise RunError(
            f"{Path(run_dir) / 'run.json'}: schema_version {version!r}, "
            f"this fibercal reads {RUN_SCHEMA_VERSION}"
        )
    return info
