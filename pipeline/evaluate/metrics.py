"""The evaluation's error figures: those of an estimate against a reference are
:mod:`pipeline.error_figures` (re-exported here), and the camera labels' against the truth."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from pipeline.error_figures import Z68, Z95, regression_metrics  # noqa: F401 (re-exported)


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
