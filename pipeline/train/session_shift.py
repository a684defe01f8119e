"""What a network learned that carries to an unseen session, and the error its std does not know.

Estimated across the leave-one-session-out folds, each fold from the other folds' held-out
sessions, and written into the run for the live estimator: the correction weight ``w`` of
``prior + w * network`` (:func:`choose_weight`, one-standard-error rule), the session shift
``s`` added in quadrature (:func:`shift_for_coverage`), and for sessions with the routine the
session prior and its per-mode interval scales (:func:`session_calibration_priors`,
:func:`scale_for_coverage`). See docs/design.md §6 and docs/session_calibration.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.folds import Fold
from pipeline.runs import DEPLOY_FOLD, fold_dir, read_json, write_json
from rig.estimator.session_calibration import (
    INTERVAL_MODES,
    LABEL_MODES,
    MIN_PRIOR_SD,
    N_KNOTS,
    ROUTINE_PHASES,
    UNCALIBRATED,
    SessionFit,
    SessionPrior,
    binned,
    design,
    fit_session,
    known_values,
)

#: Weights of the learned correction tried for unseen sessions (1: as trained, 0: prior alone).
CORRECTION_WEIGHTS = (0.0, 0.25, 0.5, 0.75, 1.0)
#: Scales of the camera update's noise per bin tried (1: ``bin_noise_sd`` as measured; smaller
#: trusts the routine's labels more), chosen per target by :func:`camera_trust`.
NOISE_SCALES = (1.0, 0.5, 0.25, 0.1)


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
    return smallest_within_one_se(mse)


def within_one_se(mse: dict[float, list[float]]) -> list[float]:
    """The keys whose mean of ``mse`` (one entry per session) is within one standard error,
    across the sessions, of the best key's mean."""
    best = min(mse, key=lambda w: np.mean(mse[w]))
    se = float(np.std(mse[best]) / np.sqrt(len(mse[best])))
    return [w for w in mse if np.mean(mse[w]) <= np.mean(mse[best]) + se]


def smallest_within_one_se(mse: dict[float, list[float]]) -> float:
    """The smallest weight of :func:`within_one_se`."""
    return min(within_one_se(mse))


def choose_calibrated_weight(
    preds: dict[str, pd.DataFrame], target: str, mode: str = "camera"
) -> float | None:
    """:func:`choose_weight` on the error a session meets after its routine: each held-out
    session of ``preds`` calibrated with ``mode``'s labels under the prior of the others
    (:func:`session_calibration_priors`, curves only), its mean squared error against the
    camera labels on its rows after the routine. None where that cannot be measured (no
    prior, or fewer than three sessions with a routine: each prior needs two others)."""
    if not preds or f"prior_{target}" not in next(iter(preds.values())).columns:
        return None
    mse: dict[float, list[float]] = {}
    for w in CORRECTION_WEIGHTS:
        shrunk_preds = {n: (p, *shrunk(p, target, w)) for n, p in preds.items()}
        priors = session_calibration_priors(shrunk_preds, target, intervals=False)
        if priors is None or len(priors) < 4:  # "all" and three sessions, each from two
            return None
        errors = after_routine_mse(shrunk_preds, target, priors, mode)
        if len(errors) < 3:
            return None
        mse[w] = errors
    return smallest_within_one_se(mse)


def after_routine_mse(
    preds: dict[str, tuple[pd.DataFrame, np.ndarray, np.ndarray]],
    target: str,
    priors: dict[str, SessionPrior],
    mode: str = "camera",
    noise_scale: float = 1.0,
) -> list[float]:
    """Each held-out session of ``preds`` (rows, deployed estimate, std) calibrated on its
    routine with ``mode``'s labels under its prior in ``priors``, the update's noise per bin
    scaled by ``noise_scale``: its mean squared error against the camera labels on its rows
    after the routine, one entry per session with a routine and rows after it."""
    errors = []
    for n, (p, pred, _) in preds.items():
        m = _routine_mask(p)
        if n not in priors or not m.any() or m.all():
            continue
        y, d = _labels(p, target), _direction(p)
        known = known_values(target, p["phase"].to_numpy(), mode, y)
        noise = noise_scale * max(priors[n].noise_sd(mode), 1e-6)  # fit_session's own floor
        fit = fit_session(pred[m], known[m], priors[n], mode, d[m], noise_sd=noise)
        e = fit.apply(pred[~m], 0.0, d[~m])[0] - y[~m]
        if np.isfinite(e).any():
            errors.append(float(np.nanmean(e * e)))
    return errors


def camera_trust(
    preds: dict[str, tuple[pd.DataFrame, np.ndarray, np.ndarray]],
    target: str,
    priors: dict[str, SessionPrior],
    scales: tuple[float, ...] = NOISE_SCALES,
) -> float:
    """The camera update's noise scale of ``scales`` the sessions of ``preds`` choose:
    each calibrated on its routine under its prior in ``priors`` (the others'), its mean squared
    error after the routine (:func:`after_routine_mse`); the correction weight's rule on the
    trust ``1 / scale``, the least trust within one standard error of the best. 1 where a
    session cannot be scored."""
    mse: dict[float, list[float]] = {}
    for k in scales:
        errors = after_routine_mse(preds, target, priors, "camera", noise_scale=k)
        if len(errors) < len(preds):
            return 1.0
        mse[1.0 / k] = errors
    return 1.0 / smallest_within_one_se(mse)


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
    # Here, not at module level: pipeline.evaluate imports this module while it loads.
    from pipeline.evaluate.metrics import Z95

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


def add_session_shift(
    run_dir: Path, folds: list[Fold], targets: list[str], weight_by: str = "camera"
) -> None:
    """Shrink each LOSO fold's correction and widen its std, from the other LOSO folds.

    Fold ``k`` gets ``correction_weight`` and ``session_shift_std`` from the other folds (module
    docstring), its predictions rewritten with them; the deploy fold records the figures of all
    LOSO folds. Both land in the fold's ``<target>.json``. ``weight_by``: the weight that serves
    a session after its ``camera`` routine best (:func:`choose_calibrated_weight`, where it can
    be measured), or the one that serves it ``uncalibrated`` (:func:`choose_weight`).
    """
    loso = [f.name for f in folds if f.name.startswith("loso-")]
    if len(loso) < 2:
        return
    preds = {n: pd.read_parquet(fold_dir(run_dir, n) / "predictions.parquet") for n in loso}
    figures: dict[str, dict[str, tuple[float, float]]] = {n: {} for n in [*loso, DEPLOY_FOLD]}
    calibration: dict[str, dict[str, SessionPrior]] = {n: {} for n in [*loso, DEPLOY_FOLD]}
    new_session: dict[str, dict[str, Any]] = {n: {} for n in loso}
    for target in targets:
        for n in [*loso, DEPLOY_FOLD]:
            others = {m: p for m, p in preds.items() if m != n}
            w = choose_calibrated_weight(others, target) if weight_by == "camera" else None
            if w is None:
                w = choose_weight(list(others.values()), target)
            figures[n][target] = (w, shift_for_coverage(list(others.values()), target, w))
        w_all = figures[DEPLOY_FOLD][target][0]
        priors = session_calibration_priors(
            {n: (p, *shrunk(p, target, w_all)) for n, p in preds.items()}, target
        )
        for n, prior in (priors or {}).items():
            calibration[DEPLOY_FOLD if n == "all" else n][target] = prior
        if priors:
            shifts = {n: figures[n][target][1] for n in loso}
            scored = new_session_scores(
                {n: (p, *shrunk(p, target, figures[n][target][0])) for n, p in preds.items()},
                target, priors, shifts,
            )  # fmt: skip
            for n, by_mode in scored.items():
                new_session[n][target] = by_mode
    for n, by_target in figures.items():
        fdir = fold_dir(run_dir, n)
        if n in preds:
            p = preds[n]
            for target, (w, s) in by_target.items():
                pred, std = shrunk(p, target, w)
                interval = calibration[n][target].predictive() if target in calibration[n] else None
                if interval is not None:  # what the exported estimator will say
                    std = interval.apply(pred, std, _direction(p))[1]
                else:
                    std = np.sqrt(std * std + s * s)
                p[f"pred_{target}"], p[f"std_{target}"] = pred, std
            p.to_parquet(fdir / "predictions.parquet", index=False)
        for target, (w, s) in by_target.items():
            path = fdir / f"{target}.json"
            if path.is_file():
                record = {**read_json(path), "correction_weight": w, "session_shift_std": s}
                if target in calibration[n]:
                    record["session_calibration"] = calibration[n][target].to_json()
                if target in new_session.get(n, {}):
                    record["new_session"] = new_session[n][target]
                write_json(path, record)


# ------------------------------------------------------------------------------ calibration
def _routine_mask(p: pd.DataFrame) -> np.ndarray:
    return p["phase"].astype(str).isin(ROUTINE_PHASES).to_numpy()


def _labels(p: pd.DataFrame, target: str) -> np.ndarray:
    y = p[target].to_numpy(np.float64).copy()
    if "label_ok" in p.columns:
        y[~p["label_ok"].to_numpy(bool)] = np.nan
    return y


def _direction(p: pd.DataFrame) -> np.ndarray:
    if "direction" not in p.columns:
        return np.zeros(len(p))
    return p["direction"].to_numpy(np.float64)


def _free_fit(
    pred: np.ndarray, y: np.ndarray, direction: np.ndarray, knots: tuple[float, ...], width: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """The session curve rows show under a vague prior: weights, which knots the data
    reached, and the bins' rms residual about it."""
    vague_sd = (1e3,) * len(knots)
    vague = SessionPrior(knots, 1e3, 1e3, width, {"camera": 1.0}, knot_sd=vague_sd,
                         direction_knot_sd=vague_sd)  # fmt: skip
    fit = fit_session(pred, y, vague, "camera", direction, noise_sd=1.0)
    pb, db, rb = binned(pred, y, direction, width)
    x = design(pb, db, knots)
    w = np.asarray(fit.weights)
    resid = rb - x @ w if pb.size else np.empty(0)
    # A knot counts as seen with about two bins' worth of support: one bin at its edge leaves
    # its weight to the vague prior's whim (the loop's, with the bins of either direction).
    reached = np.abs(x).sum(axis=0) >= 1.5
    dof = max(pb.size - int(reached.sum()), 1)
    return w, reached, float(np.sqrt(np.sum(resid**2) / dof)) if pb.size else np.nan


def scale_for_coverage(
    error: np.ndarray, net_std: np.ndarray, model_var: np.ndarray, level: float = 0.95
) -> float:
    """Smallest ``lam >= 0`` with ``|e| <= Z95 * sqrt(net_std^2 + lam^2 * model_var)`` on
    ``level`` of the rows *pooled*: the interval's session part scaled so that, over the
    sessions it is sized on, it covers ``level`` of their rows (not ``level`` of the worst).

    >>> e = np.array([0.5, 1.0, 2.0, 4.0]); v = np.ones(4)
    >>> round(scale_for_coverage(e, np.zeros(4), v, level=0.75), 4)  # 2 = 1.96 * lam
    1.0204
    >>> scale_for_coverage(e, np.full(4, 3.0), v, level=0.75)  # the network's std suffices
    0.0
    """
    # Here, not at module level: pipeline.evaluate imports this module while it loads.
    from pipeline.evaluate.metrics import Z95

    e, net, v = (np.asarray(a, np.float64).ravel() for a in (error, net_std, model_var))
    ok = np.isfinite(e) & np.isfinite(net) & np.isfinite(v) & (v > 0)
    if not ok.any():
        return 1.0
    need = np.sort(((e[ok] / Z95) ** 2 - net[ok] ** 2) / v[ok])
    # The smallest scale that covers `level` of the rows: no interpolation between rows.
    k = min(int(np.ceil(level * need.size)) - 1, need.size - 1)
    return float(np.sqrt(max(need[max(k, 0)], 0.0)))


def _model_var(fit: SessionFit, value: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """``x' S x`` of ``fit`` at ``value``: the session curve's variance there, unscaled."""
    x = design(value, direction, fit.knots)
    return np.einsum("ij,jk,ik->i", x, np.asarray(fit.cov), x)


def session_calibration_priors(
    preds: dict[str, tuple[pd.DataFrame, np.ndarray, np.ndarray]],
    target: str,
    intervals: bool = True,
) -> dict[str, SessionPrior] | None:
    """Each fold's :class:`SessionPrior` for ``target`` from the *other* folds, and ``"all"``.

    ``preds`` maps a fold to its held-out rows with the deployed estimate and network std.

    * The curve: each session's error curve over the deployed estimate, fitted on its
      routine's camera labels under a vague prior; the prior sd at each knot (``knot_sd``) and
      of the direction term are their rms over the sessions (knots the routine reached), so
      the prior is tight at rest and widens with flexion where the sessions do.
    * The residual ``r``: the rms of the rows after the routine about their session's own
      routine curve (what a perfect calibration would still miss: contact, other
      protocols); it is also the update's noise per bin (``bin_noise_sd``).
    * The interval of each mode (:data:`rig.estimator.session_calibration.INTERVAL_MODES`): the
      predictive ``net^2 + lam^2 (x' S x + r^2)``, ``S`` the prior covariance (uncalibrated)
      or the posterior after the routine, and ``lam`` the one scale with which it covers 95 %
      of the other sessions' later rows pooled (:func:`scale_for_coverage`), each session
      calibrated with the prior of the sessions other than it.

    None when fewer than two sessions have a routine. ``intervals=False`` leaves every mode's
    interval unscaled (the curves alone, for :func:`choose_calibrated_weight`).
    """
    routine = {n: _routine_mask(p) for n, (p, _, _) in preds.items()}
    usable = [n for n, m in routine.items() if m.any()]
    if len(usable) < 2:
        return None
    every = np.concatenate([preds[n][1] for n in usable])
    hi = float(np.nanpercentile(every, 98))
    knots = tuple(float(v) for v in np.linspace(0.0, max(hi, 1e-6), N_KNOTS))
    width = (knots[1] - knots[0]) / 2
    free: dict[str, tuple[np.ndarray, np.ndarray, float]] = {}
    residual: dict[str, float] = {}
    for n in usable:
        p, pred, _ = preds[n]
        y, d, m = _labels(p, target), _direction(p), routine[n]
        # The curve the routine shows: what a calibration can learn of the session.
        free[n] = _free_fit(pred[m], y[m], d[m], knots, width)
        later = ~m
        own = pred[later] + design(pred[later], d[later], knots) @ free[n][0]
        e = own - y[later]
        residual[n] = float(np.sqrt(np.nanmean(e * e))) if np.isfinite(e).any() else np.nan

    def rms(values: list[float]) -> float:
        v = np.array(values, np.float64)
        v = v[np.isfinite(v)]
        return float(np.sqrt(np.mean(v**2))) if v.size else MIN_PRIOR_SD

    def prior_from(names: list[str], noise: float = 1.0, **interval: Any) -> SessionPrior:
        w = np.array([free[n][0] for n in names])
        reached = np.array([free[n][1] for n in names])
        k = len(knots)

        def per_knot(columns: slice) -> tuple[float, tuple[float, ...]]:
            # The rms over the sessions at each knot; one no session reached keeps the rms
            # over the knots that were.
            ww, rr = w[:, columns], reached[:, columns]
            seen = ww[rr]
            sd = float(np.sqrt(np.mean(seen**2))) if seen.size else MIN_PRIOR_SD
            return sd, tuple(rms(list(ww[rr[:, j], j])) if rr[:, j].any() else sd for j in range(k))

        curve_sd, knot_sd = per_knot(slice(0, k))
        direction_sd, direction_knot_sd = per_knot(slice(k, 2 * k))
        return SessionPrior(
            knots=knots,
            curve_sd=curve_sd,
            direction_sd=direction_sd,
            bin_width=width,
            knot_sd=knot_sd,
            direction_knot_sd=direction_knot_sd,
            # The update's noise per bin: what the routine's curve still misses on the rest of
            # a session, not the routine's own scatter about it (a free ramp's few hundredths
            # of a newton would make the update trust it for the presses too).
            bin_noise_sd=max(rms([residual[n] for n in names]), 1e-3),
            noise_scale={} if noise == 1.0 else {"camera": noise},
            **interval,
        )

    def trust(pool: list[str]) -> float:
        # The camera update's noise scale the sessions of `pool` choose (camera_trust); 1 where
        # they are too few for each to have a prior from two others. Never below the routines'
        # own scatter of a bin about their curve: trusted further, the curve would follow the
        # labels' noise from bin to bin.
        if len(pool) < 3:
            return 1.0
        floor = rms([free[n][2] for n in pool]) / max(rms([residual[n] for n in pool]), 1e-3)
        scales = tuple(k for k in NOISE_SCALES if k >= floor) or (1.0,)
        sub = {n: preds[n] for n in pool}
        priors = {n: prior_from([m for m in pool if m != n]) for n in pool}
        return camera_trust(sub, target, priors, scales)

    out: dict[str, SessionPrior] = {}
    for name in [*usable, "all"]:
        others = [n for n in usable if n != name]
        if not others:
            continue
        noise = trust(others)
        if not intervals:
            out[name] = prior_from(others, noise)
            continue
        pooled: dict[str, list[tuple[np.ndarray, ...]]] = {u: [] for u in INTERVAL_MODES}
        for n in others:
            # Each session sized with the prior of the sessions other than it.
            rest = [m for m in others if m != n] or others
            r = max(rms([residual[m] for m in rest]), 1e-3)
            # Sized as the update ships: with the trust the sessions of `others` chose.
            prior = prior_from(rest, noise, residual_sd={u: r for u in INTERVAL_MODES})
            p, pred, net_std = preds[n]
            m, d, y = routine[n], _direction(p), _labels(p, target)
            later = ~m
            for mode in INTERVAL_MODES:
                if mode == UNCALIBRATED:
                    fit = prior.predictive()
                else:
                    known = known_values(target, p["phase"].to_numpy(), mode, y)
                    fit = fit_session(pred[m], known[m], prior, mode, d[m])
                assert fit is not None
                value = fit.apply(pred[later], 0.0, d[later])[0]
                var = _model_var(fit, pred[later], d[later]) + r * r
                pooled[mode].append((value - y[later], net_std[later], var))
        r_all = max(rms([residual[m] for m in others]), 1e-3)
        scale = {
            u: scale_for_coverage(*(np.concatenate(c) for c in zip(*rows, strict=True)))
            for u, rows in pooled.items()
        }
        out[name] = prior_from(
            others,
            noise,
            residual_sd={u: lam * r_all for u, lam in scale.items()},
            interval_scale=scale,
        )
    return out


def mode_estimates(
    p: pd.DataFrame,
    pred: np.ndarray,
    net_std: np.ndarray,
    target: str,
    prior: SessionPrior,
    shift_std: float = 0.0,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Value and std of ``target`` on the rows of ``p`` after its routine, in each mode.

    ``pred`` and ``net_std`` are the deployed estimate and its (weighted) network std on
    every row. ``uncalibrated``: the prior predictive interval of ``prior`` (or, for a prior
    written without it, the network std widened by ``shift_std``); ``camera`` and ``none``:
    calibrated on the routine's rows with ``prior``, as ``pipeline.calibrate`` does. What the
    exported estimator gives on the same rows.
    """
    m = _routine_mask(p)
    later = ~m
    direction = _direction(p)
    interval = prior.predictive()
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {
        UNCALIBRATED: (
            interval.apply(pred[later], net_std[later], direction[later])
            if interval is not None
            else (pred[later], np.sqrt(net_std[later] ** 2 + shift_std**2))
        ),
    }
    for mode in LABEL_MODES:
        out[mode] = _calibrated(
            p, pred, target, prior, mode, pred[later], net_std[later], direction[later]
        )
    return out


def _calibrated(
    routine: pd.DataFrame,
    pred: np.ndarray,
    target: str,
    prior: SessionPrior,
    mode: str,
    value: np.ndarray,
    net_std: np.ndarray,
    direction: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The session fit of ``routine``'s routine rows (``pred``: the deployed estimate on every
    row of it) with ``mode``'s labels, applied at the deployed ``value`` and ``net_std``."""
    m = _routine_mask(routine)
    known = known_values(target, routine["phase"].to_numpy(), mode, _labels(routine, target))
    fit = fit_session(pred[m], known[m], prior, mode, _direction(routine)[m])
    return fit.apply(value, net_std, direction)


def new_session_scores(
    preds: dict[str, tuple[pd.DataFrame, np.ndarray, np.ndarray]],
    target: str,
    priors: dict[str, SessionPrior],
    shift_std: dict[str, float],
) -> dict[str, dict[str, dict[str, float]]]:
    """How each held-out session fares after its routine, in the three modes.

    Session ``n`` is scored on its rows after the routine (:func:`mode_estimates`, with the
    prior of the *other* sessions): RMSE against the camera labels and, on the twin, against
    the truth, and the 95 % coverage (of the truth where there is one).
    ``{session fold: {mode: figures}}``.
    """
    out: dict[str, dict[str, dict[str, float]]] = {}
    for n, (p, pred, net_std) in preds.items():
        m = _routine_mask(p)
        if n not in priors or not m.any():
            continue
        later = p[~m]
        modes = mode_estimates(p, pred, net_std, target, priors[n], shift_std.get(n, 0.0))
        out[n] = {mode: figures(later, target, *vs) for mode, vs in modes.items()}
    return out


def figures(
    rows: pd.DataFrame, target: str, value: np.ndarray, std: np.ndarray
) -> dict[str, float]:
    """RMSE of ``value`` against the camera labels and (on the twin) the truth of ``rows``, and
    the share of rows inside the 95 % interval of ``std`` (about the truth where there is one)."""
    # Here, not at module level: pipeline.evaluate imports this module while it loads.
    from pipeline.evaluate.metrics import Z95

    truth_col = f"true_{target}"
    labels = _labels(rows, target)
    truth = rows[truth_col].to_numpy(np.float64) if truth_col in rows else labels
    e_truth = value - truth
    e_label = value - labels
    ok = np.isfinite(e_truth) & np.isfinite(std)
    return {
        "rmse_truth": float(np.sqrt(np.mean(e_truth[ok] ** 2))),
        "rmse_labels": float(np.sqrt(np.nanmean(e_label**2))),
        "coverage": float(np.mean(np.abs(e_truth[ok]) <= Z95 * std[ok])),
        "n": int(ok.sum()),
    }


def pooled_figures(figs: list[dict[str, float]]) -> dict[str, float]:
    """:func:`figures` of several sessions as of their rows pooled: RMSEs from the
    row-weighted mean squares, coverage row-weighted, the rows summed."""
    n = np.array([f["n"] for f in figs], np.float64)
    out = {
        key: float(np.sqrt(np.sum(n * np.square([f[key] for f in figs])) / n.sum()))
        for key in ("rmse_truth", "rmse_labels")
    }
    out["coverage"] = float(np.sum(n * np.array([f["coverage"] for f in figs])) / n.sum())
    out["n"] = int(n.sum())
    return out


def routine_span_s(p: pd.DataFrame) -> float:
    """How long the routine of ``p`` lasted (s), from its rows' times."""
    t = p["t_s"].to_numpy(np.float64)[_routine_mask(p)]
    return float(t.max() - t.min()) if t.size else 0.0


def routine_length_scores(
    session: pd.DataFrame,
    routines: dict[float, pd.DataFrame],
    target: str,
    prior: SessionPrior,
    estimate: Any,
) -> dict[float, dict[str, dict[str, float]]]:
    """How one held-out session fares after routines of other lengths on its mounting.

    ``session``: the session's rows (its own routine first); ``routines``: ``{length_s: rows}``
    of recordings of the same mounting holding only a routine of that length; ``estimate(rows)``
    gives the deployed model's value and (weighted) network std on ``rows``. Each routine is
    fitted as :func:`mode_estimates` fits the session's own, and scored on the session's rows
    after its own routine. ``{length_s: {mode: figures}}``.
    """
    later = session[~_routine_mask(session)]
    value, net_std = estimate(later)
    direction = _direction(later)
    out: dict[float, dict[str, dict[str, float]]] = {}
    for length_s, rows in sorted(routines.items()):
        if not _routine_mask(rows).any():
            continue
        pred = estimate(rows)[0]
        out[length_s] = {
            mode: figures(
                later,
                target,
                *_calibrated(rows, pred, target, prior, mode, value, net_std, direction),
            )
            for mode in LABEL_MODES
        }
    return out
