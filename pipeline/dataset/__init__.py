"""The processed dataset: one parquet file per session, one row per labelled camera frame.

Owns the schema of ``data/processed/<session>.parquet``: align writes it (:func:`write_processed`),
train and evaluate read it (:func:`read_processed`, :func:`read_sessions`), both through
:func:`check_processed`. Twin sessions for tests and studies: :mod:`pipeline.dataset.twin`.
See docs/design.md §5.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pipeline.files import write_parquet

if TYPE_CHECKING:
    import pandas as pd

# pandas is imported by the functions that read tables: pipeline.config imports this module for
# its schema constants, and a stage that never reads a table should not pay pandas' start-up.

#: Bumped when a column changes meaning; stored in the parquet file's metadata.
DATASET_SCHEMA_VERSION = 1

#: Every processed session has these columns, in this order (name -> numpy dtype kind).
COLUMNS: dict[str, str] = {
    "t_s": "f",  # frame exposure time on the host clock, s since the session's first frame
    "session": "O",
    "frame": "i",
    "flexor_mm": "f",
    "extensor_mm": "f",
    "intensity_ratio": "f",
    "photodiode_v": "f",
    "force_n": "f",
    "theta_dip_deg": "f",  # camera labels (NaN where the frame has none)
    "theta_pip_deg": "f",
    "theta_mcp_deg": "f",
    "theta_total_deg": "f",
    "label_ok": "b",
    "direction": "f",  # +1 loading, -1 unloading, turning between them (rig.features)
    "phase": "O",
}

#: Twin sessions add the truth at the same instants (never an input to training).
TRUTH_COLUMNS: dict[str, str] = {
    "true_theta_dip_deg": "f",
    "true_theta_pip_deg": "f",
    "true_theta_mcp_deg": "f",
    "true_theta_total_deg": "f",
    "true_force_n": "f",
}

#: Columns a model may learn (targets) and their truth counterparts.
TARGETS = ("theta_total_deg", "theta_dip_deg", "theta_pip_deg", "theta_mcp_deg", "force_n")


#: ``DataFrame.attrs`` key of :func:`read_sessions`: column -> files that lack it.
MISSING_COLUMNS = "missing_columns"


class DatasetError(ValueError):
    """A processed dataset is missing, or lacks a column; the message names file and column."""


def processed_path(processed_dir: str | os.PathLike[str], session: str) -> Path:
    """``<processed_dir>/<session>.parquet``."""
    return Path(processed_dir) / f"{session}.parquet"


def has_truth(df: pd.DataFrame) -> bool:
    """Whether ``df`` carries the twin's truth columns."""
    return all(c in df.columns for c in TRUTH_COLUMNS)


def check_processed(df: pd.DataFrame, source: str = "<dataframe>") -> pd.DataFrame:
    """Check ``df`` against the schema and return it with the columns in schema order.

    Raises
    ------
    DatasetError
        Naming ``source`` and the first missing column or the first column of the wrong kind.
    """
    expected = dict(COLUMNS)
    if any(c in df.columns for c in TRUTH_COLUMNS):
        expected.update(TRUTH_COLUMNS)
    for name, kind in expected.items():
        if name not in df.columns:
            raise DatasetError(f"{source}: column {name!r} is missing")
        got = df[name].dtype.kind
        ok = got == kind or (kind == "f" and got in "iu") or (kind == "O" and got in "OUT")
        if kind == "i" and got in "iu":
            ok = True
        if not ok:
            raise DatasetError(f"{source}: column {name!r} has dtype {df[name].dtype}")
    extra = [c for c in df.columns if c not in expected]
    return df[list(expected) + extra]


def write_processed(df: pd.DataFrame, path: str | os.PathLike[str]) -> Path:
    """Check and write one session atomically (``<path>.tmp`` then rename)."""
    path = Path(path)
    df = check_processed(df, str(path))
    return write_parquet(path, df)


def read_table(path: str | os.PathLike[str]) -> pd.DataFrame:
    """Read a processed session's parquet file as it is (no schema check).

    Raises
    ------
    DatasetError
        If the file does not exist or is not parquet.
    """
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no processed dataset (run `make align` first)")
    try:
        return pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise DatasetError(f"{path}: not a readable parquet file ({exc})") from exc


def read_processed(path: str | os.PathLike[str]) -> pd.DataFrame:
    """Read and check one processed session.

    Raises
    ------
    DatasetError
        If the file does not exist, is not parquet, or lacks a column.
    """
    return check_processed(read_table(path), str(path))


def read_sessions(
    processed_dir: str | os.PathLike[str],
    sessions: Iterable[str] | None = None,
    check: Callable[[pd.DataFrame, Path], object] | None = None,
) -> pd.DataFrame:
    """Concatenate processed sessions (all under ``processed_dir`` when ``sessions`` is None);
    ``check(df, path)`` sees each file's table first (:func:`pipeline.validation.check_table`)."""
    import pandas as pd

    processed_dir = Path(processed_dir)
    if sessions is None:
        paths = sorted(processed_dir.glob("*.parquet"))
        if not paths:
            raise DatasetError(f"{processed_dir}: no processed sessions (run `make align` first)")
    else:
        paths = [processed_path(processed_dir, s) for s in sessions]
    frames = [check_session_rows(read_processed(p), p) for p in paths]
    if check is not None:
        for path, df in zip(paths, frames, strict=True):
            check(df, path)
    seen: dict[int, Path] = {}
    for path, df in zip(paths, frames, strict=True):
        # The rows without their session name: a copy renamed to another session has the same.
        key = int(pd.util.hash_pandas_object(df.drop(columns="session"), index=False).sum())
        if key in seen:
            raise DatasetError(
                f"{path}: the same rows as {seen[key]} (a copy of one session under another "
                "name would count its frames twice)"
            )
        seen[key] = path
    out = pd.concat(frames, ignore_index=True)
    out["session"] = out["session"].astype(str)
    # A column some files lack is NaN in their rows after the concat: record which files, so a
    # model that needs it is told the column is missing there, not that a value is NaN.
    missing = {
        c: [str(p) for p, df in zip(paths, frames, strict=True) if c not in df.columns]
        for c in out.columns
        if c not in TRUTH_COLUMNS
    }
    out.attrs[MISSING_COLUMNS] = {c: files for c, files in missing.items() if files}
    return out


def check_session_rows(df: pd.DataFrame, path: str | os.PathLike[str]) -> pd.DataFrame:
    """Refuse a session file whose rows cannot be one session: no rows, a ``session`` value
    other than the file's name (a leave-one-session-out fold would lose it), or a frame twice
    (the same frame would land in both parts of a random split). Names the file and row."""
    path = Path(path)
    if df.empty:
        raise DatasetError(f"{path}: 0 rows (an empty session; remove it or align it again)")
    names = df["session"].astype(str).to_numpy()
    other = np.flatnonzero(names != path.stem)
    if other.size:
        i = int(other[0])
        raise DatasetError(
            f"{path}: row {i}: session {names[i]!r} disagrees with the file name "
            f"{path.stem!r} ({other.size} such rows)"
        )
    dup = np.flatnonzero(df["frame"].duplicated().to_numpy())
    if dup.size:
        i = int(dup[0])
        raise DatasetError(
            f"{path}: row {i}: frame {int(df['frame'].iloc[i])} appears more than once "
            f"({dup.size} duplicated rows)"
        )
    return df


def finite_rows(df: pd.DataFrame, columns: Iterable[str]) -> np.ndarray:
    """Boolean mask of rows where every one of ``columns`` is finite."""
    cols = list(columns)
    return np.isfinite(df[cols].to_numpy(dtype=np.float64)).all(axis=1)
