"""The twin report's tuning section writes the figures it is handed, judged against +-30 %."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.twin_report.tuning import (
    ThesisFigures,
    tuning_section,
    unseen_folds,
)


def test_the_section_prints_the_measured_figures_and_marks_the_band(tmp_path: Path) -> None:
    figures = ThesisFigures(
        {"one_session": 1.5, "three_sessions": 3.2, "unseen_session": 5.0},
        {
            "one_session": {"one-a": 1.4, "one-b": 1.6},
            "three_sessions": {"three-a+b+c": 3.2},
            "unseen_session": {"unseen-a": 4.0, "unseen-b": 6.0},
        },
    )
    # 1.5 / 1.17 = 1.28 inside, 3.2 / 2.36 = 1.36 outside, 5.0 / 5.69 = 0.88 inside.
    assert [figures.within(k) for k in figures.rmse_deg] == [True, False, True]
    lines = tuning_section(tmp_path, figures)
    rows = {line.split(" | ")[0]: line for line in lines if line.startswith("| ")}
    assert rows["| one session, 70/30"].endswith("| 1.17 | 1.50 | 1.28 | yes | 1.40, 1.60 |")
    assert rows["| three sessions pooled, 70/30"].endswith("| 2.36 | 3.20 | 1.36 | NO | 3.20 |")
    assert rows["| unseen session"].endswith("| 5.69 | 5.00 | 0.88 | yes | 4.00, 6.00 |")
    assert (tmp_path / "tuning.png").stat().st_size > 0


def test_unseen_folds_hold_each_session_out_once() -> None:
    df = pd.DataFrame({"session": ["a", "b", "a", "c", "b"]})
    folds = unseen_folds(df)
    assert [f.name for f in folds] == ["unseen-a", "unseen-b", "unseen-c"]
    for fold in folds:
        held = set(df["session"].iloc[fold.test])
        assert len(held) == 1 and held.isdisjoint(set(df["session"].iloc[fold.train]))
        assert np.union1d(fold.train, fold.test).tolist() == list(range(len(df)))
