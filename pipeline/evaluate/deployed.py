"""fibercal as deployed, beside the thesis recipe on the thesis's three protocols.

Each session's leave-one-session-out model plays the model that meets a new mounting: its
deployed estimate, uncalibrated and calibrated on the session's own routine in every mode
(:func:`pipeline.train.session_shift.mode_estimates`), scored on each protocol's test rows after
the routine beside the recipe. See docs/pipeline.md (evaluate) and docs/design.md §7.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.config import ExportConfig
from pipeline.evaluate.routine_length import fold_estimate
from pipeline.export.meta import build_meta
from pipeline.folds import Fold
from pipeline.runs import fold_dir, load_model
from pipeline.train.session_shift import mode_estimates
from rig.estimator import LiveEstimator
from rig.estimator.artifact import Artifact
from rig.estimator.session_calibration import ROUTINE_PHASES, SessionPrior

#: The target the thesis's protocols score.
TOTAL = "theta_total_deg"

Estimates = dict[str, tuple[np.ndarray, np.ndarray]]


def routine_mask(rows: pd.DataFrame) -> np.ndarray:
    """Rows of the calibration routine (``rig.estimator.session_calibration.ROUTINE_PHASES``)."""
    return rows["phase"].astype(str).isin(ROUTINE_PHASES).to_numpy()


def deployed_estimates(
    run_dir: Path, df: pd.DataFrame, folds: list[Fold], finger: Any, target: str = TOTAL
) -> Estimates:
    """``{mode: (value, std)}`` over every row of ``df``: each session's LOSO model, calibrated
    on its routine in each mode of ``rig.estimator.session_calibration.INTERVAL_MODES``
    (uncalibrated first). NaN on the routine's rows and on sessions with no LOSO model or
    session prior."""
    out: Estimates = {}
    for fold in folds:
        fdir = fold_dir(run_dir, fold.name)
        if not fold.name.startswith("loso-") or not (fdir / f"{target}.npz").is_file():
            continue
        estimate, record = fold_estimate(fdir, target, finger)
        rows = df.iloc[fold.test].reset_index(drop=True)
        routine = routine_mask(rows)
        if "session_calibration" not in record or not routine.any():
            continue
        prior = SessionPrior.from_json(record["session_calibration"])
        pred, net_std = estimate(rows)
        shift = float(record.get("session_shift_std", 0.0))
        by_mode = mode_estimates(rows, pred, net_std, target, prior, shift)
        later = fold.test[~routine]
        for mode, (v, s) in by_mode.items():  # uncalibrated, then every label mode
            value, std = out.setdefault(mode, (np.full(len(df), np.nan), np.full(len(df), np.nan)))
            value[later], std[later] = v, s
    return out


def scores(rows: pd.DataFrame, value: np.ndarray, std: np.ndarray | None = None) -> dict:
    """Total-angle RMSE against the camera labels (``label_ok`` rows) and the truth, and the
    share of the truth inside the 95 % interval of ``std``; rows without an estimate left out."""
    from pipeline.evaluate.metrics import Z95

    v = np.asarray(value, np.float64)
    labels = rows[TOTAL].to_numpy(np.float64).copy()
    labels[~rows["label_ok"].to_numpy(bool)] = np.nan
    out: dict[str, Any] = {"n": int(np.isfinite(v).sum())}
    e = v - labels
    out["rmse_labels"] = float(np.sqrt(np.nanmean(e**2))) if np.isfinite(e).any() else None
    truth_col = f"true_{TOTAL}"
    if truth_col in rows:
        e = v - rows[truth_col].to_numpy(np.float64)
        ok = np.isfinite(e)
        out["rmse_truth"] = float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else None
        if std is not None and ok.any():
            s = np.asarray(std, np.float64)
            ok &= np.isfinite(s)
            out["coverage"] = float(np.mean(np.abs(e[ok]) <= Z95 * s[ok])) if ok.any() else None
    return out


def beside_recipe(
    df: pd.DataFrame, test: np.ndarray, recipe: np.ndarray, deployed: Estimates
) -> dict[str, Any] | None:
    """On one protocol group's test rows ``test`` (positions in ``df``) after the routine: the
    recipe's prediction there (``recipe``, on every test row) and fibercal's in each mode;
    None when fibercal has no estimate on those rows."""
    if not deployed:
        return None
    rows = df.iloc[test].reset_index(drop=True)
    later = ~routine_mask(rows)
    have = np.isfinite(next(iter(deployed.values()))[0][test])
    keep = later & have
    if not keep.any():
        return None
    sub = rows[keep].reset_index(drop=True)
    out: dict[str, Any] = {"recipe": scores(sub, np.asarray(recipe, np.float64)[keep])}
    out["fibercal"] = {
        mode: scores(sub, value[test][keep], std[test][keep])
        for mode, (value, std) in deployed.items()
    }
    return out


def fold_estimator(
    run_dir: Path, info: dict[str, Any], fold_name: str, target: str, ec: ExportConfig
) -> LiveEstimator:
    """A fold's network of ``target`` as the rig would load it: the ``model.json`` export
    writes (:func:`pipeline.export.meta.build_meta`, the validity rules of ``ec``), in memory."""
    fdir = fold_dir(run_dir, fold_name)
    params, record = load_model(fdir, target)
    meta = build_meta(
        run_dir, info, target, fold_name, params, record, None, fdir, {},
        dataclasses.replace(ec, fold=fold_name), "in memory",
    )  # fmt: skip
    return LiveEstimator(_artifact(fdir, meta, params))


def _artifact(folder: Path, meta: dict[str, Any], params: dict[str, Any]) -> Artifact:
    return Artifact(
        path=folder, target=str(meta["target"]), version=str(meta["version"]),
        inputs=tuple(i["name"] for i in meta["inputs"]),
        units=tuple(str(i["unit"]) for i in meta["inputs"]),
        train_min=np.array([i["train_min"] for i in meta["inputs"]], np.float64),
        train_max=np.array([i["train_max"] for i in meta["inputs"]], np.float64),
        output_unit=str(meta["output"].get("unit", "")), params=params, meta=meta,
    )  # fmt: skip


def calibrated(
    base: LiveEstimator, labels: str, fit: dict[str, Any], figures: dict[str, Any]
) -> LiveEstimator:
    """``base`` with a session fit as ``make calibrate`` writes it into the calibrated
    version's ``model.json`` (its fit, the routine's ``label_range`` and ``input_range``), in
    memory."""
    from pipeline.calibrate import checked_ranges

    cal = {"labels": labels, "fit": fit, **checked_ranges(figures)}
    meta = {**base.artifact.meta, "session_calibration": cal}
    return LiveEstimator(_artifact(base.artifact.path, meta, base.artifact.params))


def reason_kind(reason: str) -> str:
    """A validity reason without its numbers: ``out of training range: flexor_stretch_mm``."""
    return "; ".join(part.split("=")[0].strip() for part in reason.split(";"))


def deployed_validity(
    run_dir: Path,
    info: dict[str, Any],
    df: pd.DataFrame,
    folds: list[Fold],
    targets: list[str],
    labels: str,
    ec: ExportConfig,
) -> dict[str, dict[str, Any]]:
    """Per target, the share of each unseen session's rows after its routine that the deployed
    estimator flags valid: the session's leave-one-session-out network as exported, calibrated
    on the routine with ``labels`` as ``make calibrate`` does (:func:`pipeline.calibrate.
    fit_target`: its fit and its ``label_range``). ``{target: {"valid", "rows", "sessions":
    {fold: share}, "invalid_reasons": {reason: rows}}}``; empty without a routine."""
    from pipeline.calibrate import estimate_rows, fit_target

    out: dict[str, dict[str, Any]] = {}
    for fold in folds:
        if not fold.name.startswith("loso-"):
            continue
        rows = df.iloc[fold.test].reset_index(drop=True)
        routine = routine_mask(rows)
        if not routine.any() or routine.all():
            continue
        for target in targets:
            if not (fold_dir(run_dir, fold.name) / f"{target}.npz").is_file():
                continue
            base = fold_estimator(run_dir, info, fold.name, target, ec)
            if base.session_prior is None:
                continue
            fit, figures = fit_target(base, rows[routine].reset_index(drop=True), labels)
            e = estimate_rows(calibrated(base, labels, fit, figures), rows[~routine])
            valid = np.asarray(e.valid, bool)
            entry = out.setdefault(target, {"valid": 0, "rows": 0, "sessions": {},
                                            "invalid_reasons": {}})  # fmt: skip
            entry["valid"] += int(valid.sum())
            entry["rows"] += int(valid.size)
            entry["sessions"][fold.name] = float(valid.mean())
            kinds, counts = np.unique(
                [reason_kind(str(r)) for r in np.asarray(e.reason)[~valid]], return_counts=True
            )
            for kind, n in zip(kinds.tolist(), counts.tolist(), strict=True):
                entry["invalid_reasons"][kind] = entry["invalid_reasons"].get(kind, 0) + int(n)
    for entry in out.values():
        entry["valid"] = entry["valid"] / max(entry["rows"], 1)
    return out
