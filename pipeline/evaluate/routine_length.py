"""The error after the calibration routine against the routine's length.

For each session ``make all`` recorded again with routines of other lengths
(:func:`pipeline.run_all.routine_recordings`), its leave-one-session-out model is calibrated on
each routine with the fold's session prior and scored on the session's rows after its own
routine (:func:`pipeline.train.session_shift.routine_length_scores`). See docs/pipeline.md
(evaluate).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.config import Config, routine_sessions
from pipeline.dataset import processed_path, read_processed
from pipeline.files import routine_paths, routine_recording
from pipeline.folds import Fold
from pipeline.runs import fold_dir, load_model
from pipeline.train import predict_finite, prior_values
from pipeline.train.session_shift import pooled_figures, routine_length_scores, routine_span_s
from rig.estimator.mlp import mlp_predict_numpy
from rig.estimator.session_calibration import SessionPrior
from rig.features import make_prior

Estimate = Callable[[pd.DataFrame], tuple[np.ndarray, np.ndarray]]


def fold_estimate(fold_path: Path, target: str, finger: Any) -> tuple[Estimate, dict[str, Any]]:
    """The deployed estimate of a fold's ``target`` (prior plus weighted correction, and the
    weighted network std) as a function of rows, and the fold's record."""
    params, record = load_model(fold_path, target)
    prior = make_prior(record.get("prior", "none"), target, finger)
    weight = float(record.get("correction_weight", 1.0)) if prior is not None else 1.0
    features = list(record["features"])
    network = functools.partial(mlp_predict_numpy, params=params, return_std=True)

    def estimate(rows: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
        mean, std = predict_finite(network, rows[features].to_numpy(np.float64))
        return prior_values(prior, rows) + weight * mean, weight * std

    return estimate, record


def routine_files(cfg: Config) -> dict[str, dict[float, Path]]:
    """``{session: {length_s: processed file}}`` of the routine recordings the config names."""
    processed = routine_paths(cfg)["processed"]
    return {
        session: {
            float(length_s): processed_path(processed, routine_recording(session, length_s))
            for length_s in cfg.routine_lengths_s
        }
        for session in routine_sessions(cfg)
    }


def routine_length_metrics(
    cfg: Config,
    run_dir: Path,
    df: pd.DataFrame,
    folds: list[Fold],
    targets: list[str],
) -> dict[str, Any]:
    """Per target and mode, the pooled figures after a routine of each length, over the
    sessions that have routine recordings: ``{"sessions", "lengths_s", "targets": {target:
    {mode: {length: figures}}}, "spread_over_lengths": {target: {mode: {figure: max - min}}}}``;
    empty when no session has one."""
    files = routine_files(cfg)
    per_target: dict[str, dict[str, dict[float, list[dict[str, float]]]]] = {}
    used: list[str] = []
    for fold in folds:
        if not fold.name.startswith("loso-"):
            continue
        rows = df.iloc[fold.test].reset_index(drop=True)
        sessions = rows["session"].unique().tolist()
        if len(sessions) != 1 or sessions[0] not in files:
            continue
        present = {length: p for length, p in files[sessions[0]].items() if p.is_file()}
        if not present:
            continue
        routines = {length: read_processed(p) for length, p in present.items()}
        own_s = round(routine_span_s(rows) * 2.0) / 2.0
        if own_s > 0:
            routines.setdefault(own_s, rows)
        used.append(sessions[0])
        for target in targets:
            fdir = fold_dir(run_dir, fold.name)
            if not (fdir / f"{target}.npz").is_file():
                continue
            estimate, record = fold_estimate(fdir, target, cfg.rig.finger)
            if "session_calibration" not in record:
                continue
            prior = SessionPrior.from_json(record["session_calibration"])
            scores = routine_length_scores(rows, routines, target, prior, estimate)
            by_mode = per_target.setdefault(target, {})
            for length_s, modes in scores.items():
                for mode, fig in modes.items():
                    by_mode.setdefault(mode, {}).setdefault(length_s, []).append(fig)
            uncal = (record.get("new_session") or {}).get("uncalibrated")
            if uncal is not None:  # the same rows before any routine, for the plot's reference
                for length_s in scores:
                    by_mode.setdefault("uncalibrated", {}).setdefault(length_s, []).append(uncal)
    if not per_target:
        return {}
    out: dict[str, Any] = {"sessions": used, "targets": {}}
    for target, by_mode in per_target.items():
        out["targets"][target] = {
            mode: {
                f"{length_s:g}": pooled_figures(figs)
                for length_s, figs in sorted(by_length.items())
            }
            for mode, by_length in by_mode.items()
        }
    lengths = {k for t in out["targets"].values() for m in t.values() for k in m}
    out["lengths_s"] = sorted(float(k) for k in lengths)
    # How far each mode's figures move with the length: a mode that reads no label of the
    # routine's ramp (none: its rest alone) should not move at all.
    out["spread_over_lengths"] = {
        target: {
            mode: {key: float(np.ptp([f[key] for f in by_length.values()]))
                   for key in ("rmse_truth", "coverage")}
            for mode, by_length in by_mode.items()
        }
        for target, by_mode in out["targets"].items()
    }  # fmt: skip
    return out
