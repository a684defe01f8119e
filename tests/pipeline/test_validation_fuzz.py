"""The table validators fuzzed with hypothesis, on a slice of a twin session.

Whatever one cell holds, :func:`pipeline.validation.check_table` either accepts the table or
raises :class:`~pipeline.validation.TableValueError` (never a ``KeyError``, ``TypeError`` or a
numpy error), and it refuses exactly what the rig's ranges say: a value outside its column's
range is named with its row and column, one inside is not.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.config import compose, validate_config
from pipeline.dataset import read_processed
from pipeline.validation import (
    DERIVED,
    LABELS,
    MOVING_INPUTS,
    READINGS,
    TableValueError,
    check_table,
    find_violations,
    limits_of,
)

LIMITS = limits_of(validate_config(compose([])))
ALLOW_ALL = {"allow_out_of_range": True, "allow_label_sum_mismatch": True}

FUZZ = settings(
    max_examples=60,
    derandomize=True,  # the same examples on every run
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

#: Any float a broken sensor or a careless edit could write.
VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-300.0, 300.0),
    st.sampled_from([0.0, -0.0, 1e6, -50.0, 1e-300, 5.0 + 1e-9]),
)


@pytest.fixture(scope="module")
def clean(twin_processed: Path) -> pd.DataFrame:
    """60 rows of a twin session (labelled and unlabelled), which pass every check."""
    df = read_processed(twin_processed / "twin-s1.parquet").iloc[200:260].reset_index(drop=True)
    assert find_violations(df, "t", LIMITS, need_labels=True) == []
    return df


def _kinds(df: pd.DataFrame) -> list[tuple[str, str]]:
    return [(v.kind, v.message) for v in find_violations(df, "t", LIMITS, need_labels=True)]


@FUZZ
@given(col=st.sampled_from((*READINGS, *DERIVED)), row=st.integers(0, 59), value=VALUES)
def test_a_reading_is_refused_exactly_when_the_rig_cannot_give_it(
    clean: pd.DataFrame, col: str, row: int, value: float
) -> None:
    df = clean.copy()
    df[col] = df[col].astype(np.float64)  # an integer column (direction) takes a NaN as float
    df.loc[row, col] = value
    found = _kinds(df)
    rng = LIMITS.readings.get(col)
    where = f"row {row} (frame {int(df['frame'].iloc[row])})"
    if not math.isfinite(value):
        kind, message = found[0]
        assert kind == "not_finite" and f"{where}: column {col!r} is " in message
        with pytest.raises(TableValueError):
            check_table(df, "t", LIMITS, ALLOW_ALL)  # no switch accepts a non-number
        return
    outside = rng is not None and not rng.lo <= value <= rng.hi
    hits = [m for k, m in found if k == "out_of_range" and f"reading {col} =" in m]
    assert bool(hits) == outside
    if outside:
        assert where in hits[0]
        check_table(df, "t", LIMITS, ALLOW_ALL)  # the switch accepts it
        with pytest.raises(TableValueError, match=f"reading {col} = "):
            check_table(df, "t", LIMITS, {})


@FUZZ
@given(col=st.sampled_from(LABELS), pick=st.integers(0, 10**6), value=VALUES)
def test_a_label_is_refused_exactly_when_the_finger_cannot_bend_so(
    clean: pd.DataFrame, col: str, pick: int, value: float
) -> None:
    df = clean.copy()
    ok = np.flatnonzero(df["label_ok"].to_numpy(bool))
    row = int(ok[pick % ok.size])
    df.loc[row, col] = value
    found = _kinds(df)
    rng = LIMITS.labels[col]
    where = f"row {row} (frame {int(df['frame'].iloc[row])})"
    ranged = [m for k, m in found if k == "out_of_range" and f"label {col}" in m]
    assert bool(ranged) == (not math.isfinite(value) or not rng.lo <= value <= rng.hi)
    assert all(where in m for m in ranged)
    dip, pip, mcp, total = (float(df[c].iloc[row]) for c in LABELS)
    gap = abs(total - (dip + pip + mcp))
    summed = [m for k, m in found if k == "label_sum"]
    tol = LIMITS.label_sum_tolerance_deg
    assert bool(summed) == (math.isfinite(gap) and gap > tol)
    assert all(where in m for m in summed)
    assert {k for k, _ in found} <= {"out_of_range", "label_sum"}


@FUZZ
@given(col=st.sampled_from(LABELS), pick=st.integers(0, 10**6), value=VALUES)
def test_an_unlabelled_rows_angles_are_never_judged(
    clean: pd.DataFrame, col: str, pick: int, value: float
) -> None:
    df = clean.copy()
    off = np.flatnonzero(~df["label_ok"].to_numpy(bool))
    if off.size == 0:  # the slice holds one; keep the test honest if the twin changes
        df.loc[0, "label_ok"] = False
        off = np.array([0])
    df.loc[int(off[pick % off.size]), col] = value
    assert _kinds(df) == []


@FUZZ
@given(row=st.integers(0, 59), copies=st.integers(1, 3), shift=st.integers(1, 10**6))
def test_a_row_repeated_under_new_frame_numbers_is_named(
    clean: pd.DataFrame, row: int, copies: int, shift: int
) -> None:
    extra = clean.iloc[[row] * copies].copy()
    extra["frame"] = int(clean["frame"].max()) + shift + np.arange(copies)
    df = pd.concat([clean, extra], ignore_index=True)
    dup = [m for k, m in _kinds(df) if k == "duplicate_rows"]
    assert len(dup) == 1
    assert f"row {len(clean)} (frame " in dup[0] and f"the same values as row {row} " in dup[0]
    assert f"({copies} such rows)" in dup[0]


@FUZZ
@given(col=st.sampled_from(MOVING_INPUTS), value=st.floats(0.0, 1.0))
def test_an_input_that_never_moves_is_named(clean: pd.DataFrame, col: str, value: float) -> None:
    df = clean.assign(**{col: value})
    hits = [m for k, m in _kinds(df) if k == "constant_input"]
    assert hits == [f"t: session 'twin-s1': column {col!r} is constant ({value:.6g}) over all "
                    "60 rows; its sensor did not follow the finger"]  # fmt: skip


COLUMNS = [*READINGS, *LABELS, "label_ok", "session", "frame", "tendon_force_n"]
CELLS = st.one_of(
    VALUES, st.integers(-(2**63), 2**63 - 1), st.booleans(), st.text(max_size=3), st.none()
)


@FUZZ
@given(
    data=st.dictionaries(
        st.sampled_from(COLUMNS), st.lists(CELLS, min_size=3, max_size=3), max_size=8
    ),
    need_labels=st.booleans(),
)
def test_any_table_is_judged_or_refused_by_name(data: dict, need_labels: bool) -> None:
    df = pd.DataFrame(data) if data else pd.DataFrame(index=range(3))
    try:
        found = find_violations(df, "t", LIMITS, need_labels=need_labels)
    except TableValueError as exc:  # a column that is not numbers: named
        assert str(exc).startswith("t: column ")
        return
    assert all(v.message.startswith("t") for v in found)
