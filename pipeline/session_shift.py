"""What a network learned that carries to an unseen session, and the error its std does not know.

Both are estimated across the leave-one-session-out folds, each fold from the *other* folds'
held-out sessions (never its own), and written into the run by :mod:`pipeline.train` after
every fold is saved; the deploy fold takes them from all LOSO folds and the live estimator
applies them (``model.json`` ``correction_weight`` and ``session_shift_std``):

* **Correction weight** ``w`` (targets with a prior): the estimate is ``prior + w * network``
  with ``w`` from :data:`CORRECTION_WEIGHTS` chosen on the other folds' errors against the
  labels by the one-standard-error rule (:func:`choose_weight`). A correction learned on a
  few sessions fits their geometry; on the calibrated twin it makes an unseen session worse
  than the prior alone, and this is where that is seen.
* **Session shift** ``s``: added in quadrature to the (weighted) network std, the smallest
  ``s`` with which the 95 % interval covers 95 % of *every* other fold's errors: the largest of
  the other sessions' needs (:func:`shift_for_coverage`). The MacKay std knows the noise and
  the weights, not that another session's fibre and geometry differ. Sessions are exchangeable
  draws of the rig's variation, so a new session needs more than the largest of ``n`` seen
  ones with probability ``1 / (n + 1)`` (a conformal bound at the session level). Sizing on the
  pooled rows instead let calm sessions hide another's offset: over 24 twin sessions (``make
  study-replicates``) it covered 0.864-0.890 of the joint angles' errors, this 0.897-0.918.

The random fold, tested on the sessions it trained on, is left alone. Needs two LOSO folds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.folds import Fold
from pipeline.runs import DEPLOY_FOLD, fold_dir, read_json, write_json
from rig.session_calibration import (
    LABEL_MODES,
    MIN_PRIOR_SD,
    ROUTINE_PHASES,
    SessionFit,
    SessionPrior,
    binned,
    fit_session,
    known_values,
)

#: Weights of the learned correction tried for unseen sessions (1: as trained, 0: prior alone).
CORRECTION_WEIGHTS = (0.0, 0.25, 0.5, 0.75, 1.0)
#: Two-sided 95 % normal quantile: the interval the shift is sized for.
Z95 = 1.959963984540054


def shrunk(p: pd.DataFrame, target: str, weight: float) -> tuple[np.ndarray, np.ndarray]:
    """Prediction and network std of ``target`` with the correction scaled by ``weight``."""
    pred = p[f"pred_{target}"].to_numpy(np.float64)
    std = p[f"std_{target}"].to_numpy(np.float64)
    col = f"prior_{target}"
    if col not in p.columns:
        return pred, std
    prior = p[col].to_numpy(np.float64)
    return prior + weight * (pred - prior), weight * std


def choose_weight(preds: list[pd.DataFrame], target: str) -> float:
    """The smallest weight of :data:`CORRECTION_WEIGHTS` whose mean squared error over ``preds``
    is within one standard error (across them) of the best weight's: the one-standard-error
    rule, so a correction must help clearly on sessions it never saw before it is used there
    (1 without a prior or without labels). Each session counts alike, whatever its rows."""
    if not preds or f"prior_{target}" not in preds[0].columns:
        return 1.0
    mse: dict[float, list[float]] = {}
    for w in CORRECTION_WEIGHTS:
        for p in preds:
            e = shrunk(p, target, w)[0] - p[target].to_numpy(np.float64)
            if np.isfinite(e).any():
                mse.setdefault(w, []).append(float(np.nanmean(e * e)))
    if not mse:
        return 1.0
    best = min(mse, key=lambda w: np.mean(mse[w]))
    se = float(np.std(mse[best]) / np.sqrt(len(mse[best])))
    return min(w for w in mse if np.mean(mse[w]) <= np.mean(mse[best]) + se)


def shift_for_coverage(
    preds: list[pd.DataFrame], target: str, weight: float, level: float = 0.95
) -> float:
    """Smallest ``s`` for which ``|e| <= Z95 * sqrt(std^2 + s^2)`` holds on ``level`` of the
    rows of *each* of ``preds`` (the correction scaled by ``weight``): the largest of their own
    needs, so the worst session seen sets the interval of the next.

    >>> p = pd.DataFrame({"y": [0.0, 0.0], "pred_y": [0.5, -3.0], "std_y": [0.5, 0.5]})
    >>> shift_for_coverage([p], "y", 1.0, level=0.5)  # the first row is covered as it is
    0.0
    >>> round(shift_for_coverage([p], "y", 1.0, level=1.0), 3)  # 3 = 1.96 * sqrt(0.25 + s^2)
    1.447
    >>> q = p.assign(pred_y=[0.1, 0.2])  # a calm session does not shrink the other's need
    >>> round(shift_for_coverage([p, q], "y", 1.0, level=1.0), 3)
    1.447
    """
    needs = [0.0]
    for p in preds:
        pred, std = shrunk(p, target, weight)
        e = pred - p[target].to_numpy(np.float64)
        ok = np.isfinite(e) & np.isfinite(std)
        if ok.any():
            s2 = np.sort((e[ok] / Z95) ** 2 - std[ok] ** 2)
            # The smallest s2 that covers `level` of the rows: no interpolation between rows.
            k = min(int(np.ceil(level * s2.size)) - 1, s2.size - 1)
            needs.append(float(s2[max(k, 0)]))
    return float(np.sqrt(max(needs)))


def add_session_shift(run_dir: Path, folds: list[Fold], targets: list[str]) -> None:
    """Shrink each LOSO fold's correction and widen its std, from the other LOSO folds.

    Fold ``k`` gets ``correction_weight`` and ``session_shift_std`` from the other folds (module
    docstring), its predictions rewritten with them; the deploy fold records the figures of all
    LOSO folds. Both land in the fold's ``<target>.json``.
    """
    loso = [f.name for f in folds if f.name.startswith("loso-")]
    if len(loso) < 2:
        return
    preds = {n: pd.read_parquet(fold_dir(run_dir, n) / "predictions.parquet") for n in loso}
    figures: dict[str, dict[str, tuple[float, float]]] = {n: {} for n in [*loso, DEPLOY_FOLD]}
    calibration: dict[str, dict[str, SessionPrior]] = {n: {} for n in [*loso, DEPLOY_FOLD]}
    for target in targets:
        for n in [*loso, DEPLOY_FOLD]:
            others = [p for m, p in preds.items() if m != n]
            w = choose_weight(others, target)
            figures[n][target] = (w, shift_for_coverage(others, target, w))
        w_all = figures[DEPLOY_FOLD][target][0]
        priors = session_calibration_priors(
            {n: (p, *shrunk(p, target, w_all)) for n, p in preds.items()}, target
        )
        for n, prior in (priors or {}).items():
            calibration[DEPLOY_FOLD if n == "all" else n][target] = prior
    for n, by_target in figures.items():
        fdir = fold_dir(run_dir, n)
        if n in preds:
            p = preds[n]
            for target, (w, s) in by_target.items():
                pred, std = shrunk(p, target, w)
                p[f"pred_{target}"], p[f"std_{target}"] = pred, np.sqrt(std * std + s * s)
            p.to_parquet(fdir / "predictions.parquet", index=False)
        for target, (w, s) in by_target.items():
            path = fdir / f"{target}.json"
            if path.is_file():
                record = {**read_json(path), "correction_weight": w, "session_shift_std": s}
                if target in calibration[n]:
                    record["session_calibration"] = calibration[n][target].to_json()
                write_json(path, record)


# ------------------------------------------------------------------------------ calibration
def _routine_mask(p: pd.DataFrame) -> np.ndarray:
    return p["phase"].astype(str).isin(ROUTINE_PHASES).to_numpy()


def _labels(p: pd.DataFrame, target: str) -> np.ndarray:
    y = p[target].to_numpy(np.float64).copy()
    if "label_ok" in p.columns:
        y[~p["label_ok"].to_numpy(bool)] = np.nan
    return y


def _ols_line(pred: np.ndarray, y: np.ndarray, centre: float, width: float) -> tuple[float, ...]:
    """Least-squares offset and gain change of ``y`` on ``pred`` over bins, and the bins' rms
    residual about that line (NaN without two bins)."""
    pb, rb = binned(pred, y, width)
    if pb.size < 2:
        return (np.nan, np.nan, np.nan)
    x = np.column_stack([np.ones_like(pb), pb - centre])
    coef, *_ = np.linalg.lstsq(x, rb, rcond=None)
    resid = rb - x @ coef
    return float(coef[0]), float(coef[1]), float(np.sqrt(np.mean(resid**2)))


def session_calibration_priors(
    preds: dict[str, tuple[pd.DataFrame, np.ndarray, np.ndarray]], target: str
) -> dict[str, SessionPrior] | None:
    """Each fold's :class:`SessionPrior` for ``target`` from the *other* folds, and ``"all"``.

    ``preds`` maps a fold to its held-out rows with the deployed estimate and network std.
    The prior's spread is the rms of the offsets and gain changes the camera routine finds
    on the other sessions; its residual per label mode is the smallest extra std with which
    the calibrated 95 % interval covers 95 % of every other session's later rows (the session
    shift's rule, after calibration). None when no session has a routine.
    """
    routine = {n: _routine_mask(p) for n, (p, _, _) in preds.items()}
    usable = [n for n, m in routine.items() if m.any()]
    if len(usable) < 2:
        return None
    all_pred = np.concatenate([preds[n][1][routine[n]] for n in usable])
    lo, hi = np.nanpercentile(all_pred, [2, 98])
    # The gain scales about the rest pose, where every target is 0: an error seen at rest is
    # then an offset, not a gain (which would move the far end of the range most).
    centre = 0.0
    width = float(max((hi - lo) / 12.0, 1e-6))
    lines = {}
    for n in usable:
        p, pred, _ = preds[n]
        m = routine[n]
        lines[n] = _ols_line(pred[m], _labels(p, target)[m], centre, width)

    def prior_from(names: list[str], residual: dict[str, float]) -> SessionPrior:
        a = np.array([lines[n][0] for n in names], np.float64)
        c = np.array([lines[n][1] for n in names], np.float64)
        a, c = a[np.isfinite(a)], c[np.isfinite(c)]
        return SessionPrior(
            offset_sd=float(np.sqrt(np.mean(a**2))) if a.size else MIN_PRIOR_SD["offset"],
            gain_sd=float(np.sqrt(np.mean(c**2))) if c.size else MIN_PRIOR_SD["gain"],
            centre=centre,
            bin_width=width,
            residual_sd=residual,
        )

    def bin_noise(names: list[str]) -> float:
        r = np.array([lines[n][2] for n in names], np.float64)
        r = r[np.isfinite(r)]
        return float(np.sqrt(np.mean(r**2))) if r.size else 1e-3

    out: dict[str, SessionPrior] = {}
    for name in [*usable, "all"]:
        others = [n for n in usable if n != name]
        if len(others) < 1:
            continue
        noise = max(bin_noise(others), 1e-3)
        base = prior_from(others, {mode: noise for mode in LABEL_MODES})
        needs: dict[str, float] = {}
        for mode in LABEL_MODES:
            need = [0.0]
            for n in others:
                # Each session calibrated with the prior of the sessions other than it.
                rest = [m for m in others if m != n] or others
                p, pred, net_std = preds[n]
                m = routine[n]
                known = known_values(target, p["phase"].to_numpy(), mode, _labels(p, target))
                fit = fit_session(pred[m], known[m], prior_from(rest, base.residual_sd), mode)
                later = ~m
                fit0 = SessionFit(
                    fit.offset, fit.gain, fit.cov, fit.centre, 0.0, mode, fit.n_rows, fit.n_bins
                )
                value, std = fit0.apply(pred[later], net_std[later])
                e = value - _labels(p, target)[later]
                ok = np.isfinite(e) & np.isfinite(std)
                if ok.any():
                    s2 = np.sort((e[ok] / Z95) ** 2 - std[ok] ** 2)
                    k = min(int(np.ceil(0.95 * s2.size)) - 1, s2.size - 1)
                    need.append(float(s2[max(k, 0)]))
            needs[mode] = float(np.sqrt(max(need)))
        out[name] = prior_from(others, needs)
    return out
