"""Error figures of an estimate against a reference, and of the camera labels against the truth.

:func:`regression_metrics` (RMSE, MAE, max error, bias, R, 68 %/95 % coverage) is the one
definition every command that scores an estimate uses (evaluate, calibrate, control, ``make
models compare``). See docs/design.md §7.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

#: Half-widths of the central 68 % and 95 % intervals of a normal, in standard deviations.
Z68 = 0.994457883
Z95 = 1.959963984540054


def regression_metrics(
    reference: np.ndarray, estimate: np.ndarray, std: np.ndarray | None = None
) -> dict[str, Any]:
    """Figures over the rows where reference and estimate are both finite.

    Parameters
    ----------
    reference, estimate
        Same-length arrays (labels or truth, and the model's prediction).
    std
        Predictive standard deviation of each estimate; without it the coverages are omitted.

    Returns
    -------
    dict
        ``n``, ``rmse``, ``mae``, ``max_error``, ``bias``, ``r``, and with ``std``
        ``coverage_68``, ``coverage_95`` and ``mean_std``. NaN figures where ``n`` is 0.

    Examples
    --------
    >>> m = regression_metrics(np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 3.0]))
    >>> round(m["rmse"], 4), m["max_error"]
    (0.5774, 1.0)
    """
    ref = np.asarray(reference, dtype=np.float64)
    est = np.asarray(estimate, dtype=np.float64)
    ok = np.isfinite(ref) & np.isfinite(est)
    if std is not None:
        sd = np.asarray(std, dtype=np.float64)
        ok &= np.isfinite(sd)
    n = int(ok.sum())
    out: dict[str, Any] = {"n": n}
    if n == 0:
        out.update(rmse=np.nan, mae=np.nan, max_error=np.nan, bias=np.nan, r=np.nan)
        if std is not None:
            out.update(coverage_68=np.nan, coverage_95=np.nan, mean_std=np.nan)
        return out
    err = est[ok] - ref[ok]
    r = np.nan
    if n > 1 and np.ptp(ref[ok]) > 0 and np.ptp(est[ok]) > 0:
        r = float(np.corrcoef(ref[ok], est[ok])[0, 1])
    out.update(
        rmse=float(np.sqrt(np.mean(err**2))),
        mae=float(np.mean(np.abs(err))),
        max_error=float(np.max(np.abs(err))),
        bias=float(np.mean(err)),
        r=r,
    )
    if std is not None:
        s = sd[ok]
        out.update(
            coverage_68=float(np.mean(np.abs(err) <= Z68 * s)),
            coverage_95=float(np.mean(np.abs(err) <= Z95 * s)),
            mean_std=float(np.mean(s)),
        )
    return out


def label_error(df: pd.DataFrame, targets: list[str]) -> dict[str, dict[str, Any]]:
    """Camera labels against the twin's truth, per angle target (rows with ``label_ok``)."""
    out = {}
    ok = df["label_ok"].to_numpy(dtype=bool)
    for t in targets:
        truth = f"true_{t}"
        if truth not in df.columns or not t.startswith("theta_"):
            continue
        ref = df[truth].to_numpy(np.float64)[ok]
        lab = df[t].to_numpy(np.float64)[ok]
        m = regression_metrics(ref, lab)
        err = np.abs(lab - ref)
        m["median_abs_error"] = float(np.nanmedian(err)) if err.size else np.nan
        out[t] = m
    return out
