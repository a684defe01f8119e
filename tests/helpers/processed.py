"""Processed tables in the dataset's schema, for the tests of its readers and writers."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.dataset import COLUMNS, TRUTH_COLUMNS


def processed_frame(session: str, n: int = 5, truth: bool = True) -> pd.DataFrame:
    """``n`` rows of every schema column (and the truth's), columns out of order."""
    data: dict[str, object] = {}
    for name, kind in {**COLUMNS, **(TRUTH_COLUMNS if truth else {})}.items():
        if kind == "f":
            data[name] = np.linspace(0.0, 1.0, n)
        elif kind == "i":
            data[name] = np.arange(n, dtype=np.int64)
        elif kind == "b":
            data[name] = np.ones(n, dtype=bool)
        else:
            data[name] = [session] * n
    return pd.DataFrame(data).iloc[:, ::-1]  # columns out of order on purpose
