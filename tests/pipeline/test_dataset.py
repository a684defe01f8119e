"""The processed-dataset schema: written, read back, and bad files named."""

from __future__ import annotations

import pytest

from pipeline.dataset import (
    COLUMNS,
    TRUTH_COLUMNS,
    DatasetError,
    read_processed,
    read_sessions,
    write_processed,
)
from tests.helpers.processed import processed_frame


def test_round_trip_orders_columns_and_concatenates_sessions(tmp_path) -> None:
    write_processed(processed_frame("a"), tmp_path / "a.parquet")
    write_processed(processed_frame("b", truth=False), tmp_path / "b.parquet")
    a = read_processed(tmp_path / "a.parquet")
    assert list(a.columns) == list(COLUMNS) + list(TRUTH_COLUMNS)
    both = read_sessions(tmp_path)
    assert len(both) == 10 and set(both["session"]) == {"a", "b"}
    assert not list(tmp_path.glob("*.tmp*"))


def test_missing_column_and_missing_file_are_named(tmp_path) -> None:
    df = processed_frame("a").drop(columns=["intensity_ratio"])
    with pytest.raises(DatasetError, match=r"x\.parquet: column 'intensity_ratio' is missing"):
        write_processed(df, tmp_path / "x.parquet")
    assert not (tmp_path / "x.parquet").exists()
    with pytest.raises(DatasetError, match=r"run `make align` first"):
        read_sessions(tmp_path, ["nope"])
    (tmp_path / "bad.parquet").write_bytes(b"not parquet")
    with pytest.raises(DatasetError, match=r"bad\.parquet: not a readable parquet"):
        read_processed(tmp_path / "bad.parquet")
