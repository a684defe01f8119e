"""The session-to-session error a network's own std does not know, estimated across LOSO folds.

Used by :mod:`pipeline.train` after every fold is written; the live estimator adds the deploy
fold's figure to its std (``model.json`` ``session_shift_std``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.folds import Fold
from pipeline.runs import DEPLOY_FOLD, fold_dir, read_json, write_json


def add_session_shift(run_dir: Path, folds: list[Fold], targets: list[str]) -> None:
    """Widen unseen-session stds by the session-to-session error the network's own std misses.

    The MacKay std knows the noise and the weights, not that another session's fibre and
    geometry differ. For each leave-one-session-out fold ``k`` the excess squared error
    ``mean(e^2 - std^2)`` of the *other* LOSO folds' held-out sessions estimates that shift
    (never session ``k``'s own errors); its square root is added in quadrature to fold ``k``'s
    stds and recorded as ``session_shift_std``. The deploy fold records the shift of all LOSO
    folds (the live estimator adds it). The random fold, tested on the sessions it trained on,
    is left alone. Needs at least two LOSO folds.
    """
    loso = [f.name for f in folds if f.name.startswith("loso-")]
    if len(loso) < 2:
        return
    preds = {n: pd.read_parquet(fold_dir(run_dir, n) / "predictions.parquet") for n in loso}
    shift: dict[str, dict[str, float]] = {n: {} for n in [*loso, DEPLOY_FOLD]}
    for target in targets:
        excess = {}
        for n, p in preds.items():
            e2 = (p[target] - p[f"pred_{target}"]) ** 2 - p[f"std_{target}"] ** 2
            excess[n] = float(np.nanmean(e2)) if np.isfinite(e2).any() else 0.0
        for n in loso:
            others = [v for m, v in excess.items() if m != n]
            shift[n][target] = math.sqrt(max(0.0, float(np.mean(others))))
        shift[DEPLOY_FOLD][target] = math.sqrt(max(0.0, float(np.mean(list(excess.values())))))
    for n, by_target in shift.items():
        fdir = fold_dir(run_dir, n)
        if n in preds:
            p = preds[n]
            for target, s in by_target.items():
                p[f"std_{target}"] = np.sqrt(p[f"std_{target}"] ** 2 + s * s)
            p.to_parquet(fdir / "predictions.parquet", index=False)
        for target, s in by_target.items():
            path = fdir / f"{target}.json"
            if path.is_file():
                write_json(path, {**read_json(path), "session_shift_std": s})
