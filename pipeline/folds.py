"""Folds and training rows: which rows each network learns from, and the checks on them.

Shared by ``make train`` and ``make evaluate`` (the baselines fit exactly the model's rows). A
fold is a named pair of row-index arrays into the pooled sessions: ``random`` (70/30),
``loso-<session>`` and ``deploy`` (every row). Rows without a usable camera label never train an
angle network but are still predicted and scored. Every check names the column, session and
frame. See docs/design.md §9.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.config import SplitConfig
from pipeline.dataset import MISSING_COLUMNS
from pipeline.runs import DEPLOY_FOLD

#: Targets that are camera-labelled joint angles (the rest, force, comes from the load cells).
ANGLE_TARGETS = ("theta_total_deg", "theta_dip_deg", "theta_pip_deg", "theta_mcp_deg")


class TrainingDataError(ValueError):
    """Training rows that cannot be used; the message names column, session and frame."""


@dataclass(frozen=True)
class Fold:
    """One train/test division of the pooled rows (indices into the pooled frame)."""

    name: str
    train: np.ndarray
    test: np.ndarray

    def sessions(self, df: pd.DataFrame, which: str) -> list[str]:
        idx = self.train if which == "train" else self.test
        return sorted(df["session"].iloc[idx].unique().tolist())


def make_folds(df: pd.DataFrame, split: SplitConfig) -> list[Fold]:
    """The folds of ``split.kind`` (``random``, ``loso`` or ``both``) plus ``deploy``.

    Raises
    ------
    TrainingDataError
        If leave-one-session-out is asked for with fewer than two sessions.
    """
    n = len(df)
    folds: list[Fold] = []
    if split.kind in ("random", "both"):
        perm = np.random.default_rng(split.seed).permutation(n)
        n_train = round(split.train_fraction * n)
        folds.append(Fold("random", np.sort(perm[:n_train]), np.sort(perm[n_train:])))
    if split.kind in ("loso", "both"):
        sessions = sorted(df["session"].unique())
        if len(sessions) < 2:
            raise TrainingDataError(
                f"split.kind={split.kind}: leave-one-session-out needs at least two sessions, "
                f"got {sessions}"
            )
        values = df["session"].to_numpy()
        for s in sessions:
            folds.append(
                Fold(f"loso-{s}", np.flatnonzero(values != s), np.flatnonzero(values == s))
            )
    folds.append(Fold(DEPLOY_FOLD, np.arange(n), np.arange(0)))
    return folds


def check_columns(df: pd.DataFrame, columns: list[str], source: str) -> None:
    """Every column a model needs must exist (named with the files it was looked for in)."""
    lacking = df.attrs.get(MISSING_COLUMNS, {})
    for c in columns:
        if c not in df.columns:
            raise TrainingDataError(f"{source}: column {c!r} is missing (needed by the model)")
        if c in lacking:
            raise TrainingDataError(
                f"{', '.join(lacking[c])}: column {c!r} is missing (needed by the model; other "
                "files have it)"
            )


def _where(df: pd.DataFrame, i: int) -> str:
    row = df.iloc[i]
    return f"session {row['session']!r}, frame {int(row['frame'])}"


def training_rows(
    df: pd.DataFrame, idx: np.ndarray, features: list[str], target: str, stride: int = 1
) -> tuple[np.ndarray, dict[str, int]]:
    """Rows of ``idx`` a network for ``target`` trains on, and the counts of those left out.

    Angle targets use rows with ``label_ok``; force uses every row. A used row with a non-finite
    feature or target is an error (the align stage should have flagged it), not a silent drop.
    ``stride`` keeps every k-th usable row (consecutive 30 Hz frames are near duplicates).

    Raises
    ------
    TrainingDataError
        Naming the column, session and frame of the first non-finite value.
    """
    idx = np.asarray(idx)
    counts = {"candidates": int(idx.size), "excluded_label": 0}
    if target in ANGLE_TARGETS:
        ok = df["label_ok"].to_numpy(dtype=bool)[idx]
        counts["excluded_label"] = int((~ok).sum())
        idx = idx[ok]
    for col in [*features, target]:
        values = df[col].to_numpy(dtype=np.float64)[idx]
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            i = int(idx[bad[0]])
            raise TrainingDataError(
                f"column {col!r} is {float(values[bad[0]])!r} at {_where(df, i)} ({bad.size} "
                f"such rows among those used to train {target}); fix or flag them in align"
            )
    idx = idx[::stride]
    counts["used"] = int(idx.size)
    return idx, counts


def check_inputs(
    df: pd.DataFrame,
    idx: np.ndarray,
    features: list[str],
    target: str,
    n_parameters: int,
    fold: str,
) -> None:
    """A constant input or target, or fewer rows than parameters, is an error naming it."""
    sessions = sorted(df["session"].iloc[idx].unique().tolist()) if idx.size else []
    for col in [*features, target]:
        values = df[col].to_numpy(dtype=np.float64)[idx]
        if values.size and np.ptp(values) == 0.0:
            kind = "target" if col == target else "input"
            raise TrainingDataError(
                f"fold {fold}, target {target}: {kind} column {col!r} is constant "
                f"({values[0]!r}) over the {values.size} training rows of sessions {sessions}"
            )
    if idx.size < n_parameters:
        raise TrainingDataError(
            f"fold {fold}, target {target}: {idx.size} training rows (sessions {sessions}) but "
            f"the network has {n_parameters} parameters; use fewer hidden_units or more data"
        )


def task_seed(base: int, *names: str) -> int:
    """A stable seed for one fit from the split seed and the fold/target names."""
    return (int(base) * 1_000_003 + zlib.crc32("/".join(names).encode())) % (2**31 - 1)
