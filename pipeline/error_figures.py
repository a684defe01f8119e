"""Error figures of an estimate against a reference (DESIGN §7): RMSE, MAE, max error, bias, R,
and how often the reference falls inside the 68 % and 95 % intervals of the estimate. One
definition for every stage that scores an estimate (evaluate, calibrate, control, ``make
models compare``); numpy only, so a light command need not import the evaluation."""

from __future__ import annotations

from typing import Any

import numpy as np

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
