"""Calibration by touch on unseen sessions, beside the other modes, as the rig runs it.

For each session with a touch recording of its mounting (:func:`touch_file`, under
``paths.routines``), its leave-one-session-out networks as export writes them are calibrated on
the touches (:func:`pipeline.calibrate.touch.fit_touch_estimators`), on nothing but the rest
(``none``) and on the session's own camera routine, and scored against the truth on the
session's rows after its own routine. See docs/session_calibration.md (calibration by touch).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.config import Config, ExportConfig
from pipeline.dataset import processed_path, read_processed
from pipeline.evaluate.deployed import calibrated, fold_estimator, routine_mask
from pipeline.files import routine_paths, touch_recording
from pipeline.folds import Fold
from pipeline.runs import fold_dir
from rig.estimator import LiveEstimator

#: The modes scored, on the same rows: the deployed networks, then each way of calibrating them.
MODES = ("uncalibrated", "none", "camera", "touch")


def touch_file(cfg: Config, session: str) -> Path:
    """Where the processed touch recording of ``session``'s mounting is read from."""
    return processed_path(routine_paths(cfg)["processed"], touch_recording(session))


def figures(rows: pd.DataFrame, target: str, est: LiveEstimator) -> dict[str, float]:
    """RMSE vs truth, the truth's share inside the 95 % interval, and the share flagged valid,
    over ``rows``; with the sums that pool them over sessions."""
    from pipeline.calibrate import estimate_rows
    from pipeline.evaluate.metrics import Z95

    e = estimate_rows(est, rows)
    value, std = np.asarray(e.value, np.float64), np.asarray(e.std, np.float64)
    err = value - rows[f"true_{target}"].to_numpy(np.float64)
    ok = np.isfinite(err)
    covered = ok & np.isfinite(std) & (np.abs(err) <= Z95 * np.where(np.isfinite(std), std, 0.0))
    return {
        "n": int(ok.sum()),
        "sum_sq": float(np.sum(err[ok] ** 2)),
        "covered": int(covered.sum()),
        "valid": int(np.asarray(e.valid, bool).sum()),
        "rows": len(rows),
    }


def pooled(parts: list[dict[str, float]]) -> dict[str, float | None]:
    n = sum(p["n"] for p in parts)
    rows = sum(p["rows"] for p in parts)
    return {
        "rmse_truth": float(np.sqrt(sum(p["sum_sq"] for p in parts) / n)) if n else None,
        "coverage": sum(p["covered"] for p in parts) / n if n else None,
        "valid": sum(p["valid"] for p in parts) / rows if rows else None,
        "n": int(n),
    }


def session_modes(
    cfg: Config,
    session_rows: pd.DataFrame,
    touch_rows: pd.DataFrame | None,
    bases: dict[str, LiveEstimator],
    session: str,
) -> tuple[dict[str, dict[str, LiveEstimator]], dict[str, Any] | None]:
    """``{mode: {target: estimator}}`` of one session in every mode of :data:`MODES` (touch
    only with ``touch_rows``), and the mounting the touches found; a touch that cannot be used
    is a :class:`rig.touch_calibration.TouchError` naming the session and posture."""
    from pipeline.calibrate import fit_target
    from pipeline.calibrate.touch import fit_touch_estimators, touch_routine_rows

    fits, mount = None, None
    if touch_rows is not None:
        routine = touch_routine_rows(touch_rows, session)
        fits, mount = fit_touch_estimators(cfg, routine, session, bases)
    own = session_rows[routine_mask(session_rows)].reset_index(drop=True)
    modes: dict[str, dict[str, LiveEstimator]] = {"uncalibrated": dict(bases)}
    for labels in ("none", "camera"):
        modes[labels] = {
            t: calibrated(b, labels, *fit_target(b, own, labels)) for t, b in bases.items()
        }
    if fits is not None:
        modes["touch"] = {t: calibrated(b, "touch", *fits[t]) for t, b in bases.items()}
    return modes, mount


def touch_metrics(
    cfg: Config,
    run_dir: Path,
    info: dict[str, Any],
    df: pd.DataFrame,
    folds: list[Fold],
    targets: list[str],
    ec: ExportConfig,
) -> dict[str, Any]:
    """Per mode and target, the pooled figures over the unseen sessions whose mounting has a
    touch recording: ``{"sessions", "refused": {session: reason}, "targets": {target: {mode:
    {rmse_truth, coverage, valid, n, sessions: {session: {...}}}}}, "mountings": {session:
    ...}}``; empty when no session has a touch recording."""
    from rig.touch_calibration import TouchError

    parts: dict[str, dict[str, dict[str, dict[str, float]]]] = {}
    out: dict[str, Any] = {"sessions": [], "refused": {}, "mountings": {}}
    for fold in folds:
        if not fold.name.startswith("loso-"):
            continue
        rows = df.iloc[fold.test].reset_index(drop=True)
        sessions = rows["session"].unique().tolist()
        recording = touch_file(cfg, sessions[0]) if len(sessions) == 1 else None
        if recording is None or not recording.is_file():
            continue
        session = sessions[0]
        own = routine_mask(rows)
        if not own.any() or own.all():
            continue
        fdir = fold_dir(run_dir, fold.name)
        have = [t for t in targets if (fdir / f"{t}.npz").is_file()]
        bases = {t: fold_estimator(run_dir, info, fold.name, t, ec) for t in have}
        try:
            modes, mount = session_modes(cfg, rows, read_processed(recording), bases, session)
        except TouchError as exc:
            out["refused"][session] = str(exc)
            continue
        later = rows[~own].reset_index(drop=True)
        out["sessions"].append(session)
        out["mountings"][session] = mount
        for mode, estimators in modes.items():
            for target, est in estimators.items():
                by_mode = parts.setdefault(target, {}).setdefault(mode, {})
                by_mode[session] = figures(later, target, est)
    if not out["sessions"] and not out["refused"]:
        return {}
    out["targets"] = {
        target: {
            mode: {
                **pooled(list(per.values())),
                "sessions": {s: pooled([p]) for s, p in per.items()},
            }
            for mode, per in by_mode.items()
        }
        for target, by_mode in parts.items()
    }
    return out
