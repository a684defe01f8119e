"""Physical checks of a processed table at the door of every stage that reads one.

:func:`check_table` raises :class:`TableValueError` naming the file, session, row and column of
the first label or reading the rig cannot produce (``configs/rig``), or of a table that is not
one session's worth of data; each kind has a ``validation.allow_*`` switch that makes it a
warning (a non-finite reading and an empty table are always refused). The checks and their
bounds: docs/pipeline.md (checks at the door).
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.dataset import DatasetError, check_processed, read_table
from rig.config import JOINTS

if TYPE_CHECKING:
    import pandas as pd

    from pipeline.config import Config, ValidationConfig
    from rig.config import RigConfig

log = logging.getLogger(__name__)

#: Readings every processed row has; none may be NaN or infinite.
READINGS = ("flexor_mm", "extensor_mm", "intensity_ratio", "photodiode_v", "force_n")
#: Readings of a sensor that may not be fitted (NaN there), checked where they are finite.
OPTIONAL_READINGS = ("tendon_force_n",)
#: Columns align derives for every row, which models take as inputs: finite where present.
DERIVED = ("direction", "flexor_load", "extensor_load", "flexor_stretch_mm", "extensor_stretch_mm")
#: Inputs a session must move: a travel or a light that never changes is a dead sensor.
MOVING_INPUTS = ("flexor_mm", "extensor_mm", "intensity_ratio")
#: Camera labels, checked on ``label_ok`` rows.
LABELS = tuple(f"theta_{j}_deg" for j in (*JOINTS, "total"))

#: Kind of violation -> the ``validation`` switch that accepts it (``None``: never accepted).
SWITCHES: dict[str, str | None] = {
    "empty": None,
    "not_finite": None,
    "out_of_range": "allow_out_of_range",
    "label_sum": "allow_label_sum_mismatch",
    "duplicate_rows": "allow_duplicate_rows",
    "constant_input": "allow_constant_inputs",
    "few_rows": "allow_few_rows",
    "unlabelled": "allow_unlabelled",
}


class TableValueError(DatasetError):
    """A table holds values the rig cannot produce; the message names file, row and column."""


@dataclass(frozen=True)
class Range:
    """A closed interval of one column, its unit and the config keys it comes from."""

    lo: float
    hi: float
    unit: str
    source: str

    def text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"[{_num(self.lo)}, {_num(self.hi)}]{unit} ({self.source})"


@dataclass(frozen=True)
class Limits:
    """What a table is checked against (:func:`limits_of`)."""

    labels: Mapping[str, Range]
    readings: Mapping[str, Range]
    label_sum_tolerance_deg: float | None
    min_rows: int


@dataclass(frozen=True)
class Violation:
    """One kind of violation in one table: its :data:`SWITCHES` kind and the full message."""

    kind: str
    message: str


def rig_limits(rig: RigConfig, angle_margin_deg: float, min_rows: int) -> Limits:
    """The ranges of ``rig`` (:class:`rig.config.RigConfig`) as :class:`Limits`."""
    stops = rig.finger.hard_stops_deg
    margin = float(angle_margin_deg)
    labels = {}
    for joint in JOINTS:
        lo, hi = getattr(stops, joint)
        src = f"rig.finger.hard_stops_deg.{joint} +- markers.angle_margin_deg"
        labels[f"theta_{joint}_deg"] = Range(lo - margin, hi + margin, "deg", src)
    total_lo = sum(getattr(stops, j)[0] for j in JOINTS)
    total_hi = sum(getattr(stops, j)[1] for j in JOINTS)
    labels["theta_total_deg"] = Range(
        total_lo - 3 * margin,
        total_hi + 3 * margin,
        "deg",
        "the hard stops' sum +- 3 markers.angle_margin_deg",
    )
    lo_mm, hi_mm = rig.motor.safe_travel_mm
    travel_margin = rig.motor.travel_margin_mm
    readings: dict[str, Range] = {}
    if travel_margin is not None:
        for col in ("flexor_mm", "extensor_mm"):
            src = "rig.motor.safe_travel_mm +- travel_margin_mm"
            readings[col] = Range(lo_mm - travel_margin, hi_mm + travel_margin, "mm", src)
    capacity = rig.board.load_cell_capacity_n
    # force_n is the 2-norm of the stage's x and z load cells, each read up to its capacity.
    readings["force_n"] = Range(
        0.0,
        math.hypot(capacity, capacity),
        "N",
        "0 to the 2-norm of two rig.board.load_cell_capacity_n",
    )
    readings["tendon_force_n"] = Range(
        -capacity, capacity, "N", "+- rig.board.load_cell_capacity_n"
    )
    readings["photodiode_v"] = Range(0.0, rig.board.vref_v, "V", "0 to rig.board.vref_v")
    readings["intensity_ratio"] = Range(0.0, math.inf, "", "a ratio of light intensities")
    return Limits(labels, readings, rig.camera.label_sum_tolerance_deg, int(min_rows))


def limits_of(cfg: Config) -> Limits:
    """The limits of a composed, validated config: its rig, marker margin and ``min_rows``."""
    return rig_limits(cfg.rig, cfg.markers.angle_margin_deg, cfg.validation.min_rows)


def _num(v: float) -> str:
    if isinstance(v, float) and math.isnan(v):
        return "NaN"
    return f"{v:.6g}"


def _where(df: pd.DataFrame, source: str, i: int) -> str:
    """``<source>: session 'x', row i (frame f)``."""
    session = str(df["session"].iloc[i]) if "session" in df.columns else "?"
    frame = f" (frame {df['frame'].iloc[i]})" if "frame" in df.columns else ""
    return f"{source}: session {session!r}, row {i}{frame}"


def _session(df: pd.DataFrame, source: str) -> str:
    if "session" in df.columns and len(df):
        names = sorted({str(s) for s in df["session"].unique()})
        return f"{source}: session {', '.join(repr(n) for n in names)}"
    return f"{source}:"


def _values(df: pd.DataFrame, col: str, source: str) -> np.ndarray:
    try:
        return df[col].to_numpy(np.float64)
    except (TypeError, ValueError) as exc:
        raise TableValueError(
            f"{source}: column {col!r} is not numeric (dtype {df[col].dtype})"
        ) from exc


def _first(
    df: pd.DataFrame, source: str, bad: np.ndarray, kind: str, what: Callable[[int], str]
) -> list[Violation]:
    """The violation at the first row of ``bad`` (none if it is all false), with the count."""
    if not bad.any():
        return []
    i = int(np.flatnonzero(bad)[0])
    return [Violation(kind, f"{_where(df, source, i)}: {what(i)} ({int(bad.sum())} such rows)")]


def _outside(
    df: pd.DataFrame, source: str, col: str, rng: Range, rows: np.ndarray, what: str
) -> list[Violation]:
    """``col`` finite and outside ``rng`` on the first of ``rows``."""
    v = _values(df, col, source)
    bad = rows & np.isfinite(v) & ((v < rng.lo) | (v > rng.hi))
    unit = f" {rng.unit}" if rng.unit else ""
    return _first(
        df, source, bad, "out_of_range",
        lambda i: f"{what} {col} = {_num(v[i])}{unit} is outside {rng.text()}",
    )  # fmt: skip


def _reading_violations(df: pd.DataFrame, source: str, limits: Limits) -> list[Violation]:
    out = []
    for col in (*READINGS, *DERIVED):
        if col in df.columns:
            v = _values(df, col, source)
            out += _first(
                df, source, ~np.isfinite(v), "not_finite",
                lambda i, col=col, v=v: f"column {col!r} is {_num(v[i])}",
            )  # fmt: skip
    every = np.ones(len(df), bool)
    for col in (*READINGS, *OPTIONAL_READINGS):
        rng = limits.readings.get(col)
        if col in df.columns and rng is not None:
            out += _outside(df, source, col, rng, every, "reading")
    return out


def _label_violations(
    df: pd.DataFrame, source: str, limits: Limits, need_labels: bool
) -> list[Violation]:
    if "label_ok" not in df.columns:
        return []
    ok = df["label_ok"].to_numpy(bool)
    out = []
    for col in LABELS:
        rng = limits.labels.get(col)
        if col in df.columns and rng is not None:
            v = _values(df, col, source)
            out += _first(
                df, source, ok & ~np.isfinite(v), "out_of_range",
                lambda i, col=col, v=v: f"label {col} is {_num(v[i])} on a label_ok row",
            )  # fmt: skip
            out += _outside(df, source, col, rng, ok, "label")
    tol = limits.label_sum_tolerance_deg
    if tol is not None and all(c in df.columns for c in LABELS):
        dip, pip, mcp, total = (_values(df, c, source) for c in LABELS)
        joints = dip + pip + mcp
        gap = np.abs(total - joints)
        out += _first(
            df, source, ok & np.isfinite(gap) & (gap > tol), "label_sum",
            lambda i: f"label theta_total_deg = {_num(total[i])} deg differs from DIP + PIP + "
            f"MCP = {_num(joints[i])} deg by {_num(gap[i])} deg, more than "
            f"rig.camera.label_sum_tolerance_deg = {_num(tol)}",
        )  # fmt: skip
    if need_labels and not ok.any():
        out.append(
            Violation(
                "unlabelled",
                f"{_session(df, source)}: no camera-labelled frame (label_ok is false on "
                f"all {len(df)} rows); tune the marker thresholds on one of its frames with "
                '`make markers-tune ARGS="markers_tune.image=<its recording> '
                'markers_tune.frame=<N>"`, then extract and align again',
            )
        )
    return out


def _session_violations(df: pd.DataFrame, source: str, limits: Limits) -> list[Violation]:
    """What makes a table not one session's worth of data: too few rows, a repeated row, an
    input that never moves."""
    n, out = len(df), []
    if n < limits.min_rows:
        rows = "1 row" if n == 1 else f"{n} rows"
        out.append(
            Violation(
                "few_rows",
                f"{_session(df, source)}: {rows}, at least {limits.min_rows} are needed "
                "(validation.min_rows)",
            )
        )
    others = [c for c in df.columns if c != "frame"]
    if others:
        dup = df.duplicated(subset=others, keep="first").to_numpy()
        out += _first(
            df, source, dup, "duplicate_rows",
            lambda i: f"the same values as row {int(np.flatnonzero(_same_rows(df, others, i))[0])}"
            " under another frame number",
        )  # fmt: skip
    for col in MOVING_INPUTS:
        if col not in df.columns:
            continue
        v = _values(df, col, source)
        v = v[np.isfinite(v)]
        if v.size >= 2 and np.ptp(v) == 0.0:
            out.append(
                Violation(
                    "constant_input",
                    f"{_session(df, source)}: column {col!r} is constant ({_num(v[0])}) over "
                    f"all {n} rows; its sensor did not follow the finger",
                )
            )
    return out


def find_violations(
    df: pd.DataFrame, source: str, limits: Limits, *, need_labels: bool = False
) -> list[Violation]:
    """Every kind of violation in ``df`` (one table, normally one session), first row of each.

    Parameters
    ----------
    df
        A processed-schema table (:mod:`pipeline.dataset`).
    source
        The file it was read from, for the messages.
    limits
        :func:`limits_of` the config.
    need_labels
        Whether a session without one ``label_ok`` row is a violation (angle targets).
    """
    if len(df) == 0:
        return [Violation("empty", f"{source}: the table is empty (0 rows)")]
    few, rest = _session_violations(df, source, limits), []
    rest += _reading_violations(df, source, limits)
    rest += _label_violations(df, source, limits, need_labels)
    # Too few rows first: a one-row session is better told so than by what its row lacks.
    return (
        [v for v in few if v.kind == "few_rows"] + rest + [v for v in few if v.kind != "few_rows"]
    )


def _same_rows(df: pd.DataFrame, columns: list[str], i: int) -> np.ndarray:
    """Rows equal to row ``i`` in ``columns`` (NaN equal to NaN, as ``duplicated`` has it)."""
    sub = df[columns]
    row = sub.iloc[i]
    same = np.ones(len(df), bool)
    for c in columns:
        col = sub[c]
        if row[c] is None or (isinstance(row[c], float) and math.isnan(row[c])):
            same &= col.isna().to_numpy()
        else:
            same &= (col == row[c]).to_numpy(bool)
    return same


def check_table(
    df: pd.DataFrame,
    source: str,
    limits: Limits,
    allow: ValidationConfig | Mapping[str, Any],
    *,
    need_labels: bool = False,
) -> list[str]:
    """Refuse ``df`` at the first violation its ``allow`` switches do not accept.

    Returns the messages of the accepted violations (each also logged as a warning).

    Raises
    ------
    TableValueError
        With the message of the first refused violation and the switch that would accept it.
    """
    return raise_or_warn(find_violations(df, source, limits, need_labels=need_labels), allow)


def _allowed(allow: ValidationConfig | Mapping[str, Any], switch: str) -> bool:
    if isinstance(allow, Mapping):
        return bool(allow.get(switch, False))
    return bool(getattr(allow, switch, False))


def merged_switches(*sources: ValidationConfig | Mapping[str, Any] | None) -> dict[str, bool]:
    """Each ``allow_*`` switch on where any of ``sources`` turns it on: a stage that rereads a
    run's tables accepts what the run was trained with (its recorded ``validation``)."""
    names = [s for s in SWITCHES.values() if s is not None]
    return {name: any(_allowed(src, name) for src in sources if src is not None) for name in names}


def check_trained_range(
    name: str, lo: float, hi: float, limits: Limits, source: str
) -> Violation | None:
    """A range a network was trained on (an input's or its target's) outside the rig's."""
    rng = limits.labels.get(name) or limits.readings.get(name)
    if rng is None:
        return None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return Violation("not_finite", f"{source}: {name} was trained on [{_num(lo)}, {_num(hi)}]")
    if lo >= rng.lo and hi <= rng.hi:
        return None
    return Violation(
        "out_of_range",
        f"{source}: {name} was trained on [{_num(lo)}, {_num(hi)}], outside {rng.text()}",
    )


def raise_or_warn(
    violations: Iterable[Violation], allow: ValidationConfig | Mapping[str, Any]
) -> list[str]:
    """Raise :class:`TableValueError` at the first of ``violations`` that ``allow`` does not
    accept; return (and log) the messages of those it accepts."""
    warnings = []
    for v in violations:
        switch = SWITCHES[v.kind]
        if switch is not None and _allowed(allow, switch):
            msg = f"{v.message} (accepted: validation.{switch}=true)"
            log.warning("%s", msg)
            warnings.append(msg)
            continue
        hint = f"; fix the table, or pass validation.{switch}=true to accept it" if switch else ""
        raise TableValueError(v.message + hint)
    return warnings


def read_checked(
    path: str | os.PathLike[str],
    cfg: Config,
    *,
    session: str | None = None,
    need_labels: bool = False,
    allow: ValidationConfig | Mapping[str, Any] | None = None,
    columns: Mapping[str, str] | None = None,
) -> pd.DataFrame:
    """Read one processed table and check it at a stage's door: a file that cannot be read, an
    empty table, a missing column and every violation of :func:`check_table` are one line,
    starting with ``session`` when given, naming the file (and the row and column).

    ``allow`` replaces ``cfg.validation``'s switches (e.g. :func:`merged_switches`);
    ``columns`` names more columns the table must have, with what needs each
    (:func:`model_inputs`).

    Raises
    ------
    DatasetError
        :class:`TableValueError` for values, ``DatasetError`` for the file and its columns.
    """
    prefix = f"{session}: " if session else ""
    try:
        df = read_table(path)
    except DatasetError as exc:
        if not prefix:
            raise
        raise type(exc)(f"{prefix}{exc}") from None
    return checked_frame(
        df, str(path), cfg, session=session, need_labels=need_labels, allow=allow, columns=columns
    )


def checked_frame(
    df: pd.DataFrame,
    source: str,
    cfg: Config,
    *,
    session: str | None = None,
    need_labels: bool = False,
    allow: ValidationConfig | Mapping[str, Any] | None = None,
    columns: Mapping[str, str] | None = None,
) -> pd.DataFrame:
    """:func:`read_checked`'s checks on a table already in memory (``source`` names it)."""
    prefix = f"{session}: " if session else ""
    try:
        if df.empty:
            raise TableValueError(f"{source}: the table is empty (0 rows); align the session again")
        df = check_processed(df, source)
        for col, user in (columns or {}).items():
            if col not in df.columns:
                raise DatasetError(f"{source}: column {col!r} is missing (an input of {user})")
        check_table(
            df,
            source,
            limits_of(cfg),
            cfg.validation if allow is None else allow,
            need_labels=need_labels,
        )
    except DatasetError as exc:
        if not prefix:
            raise
        # The same message with the session first (one line: the cause is in it already).
        raise type(exc)(f"{prefix}{exc}") from None
    return df


def model_inputs(models_dir: str | os.PathLike[str]) -> dict[str, str]:
    """Input column -> ``"<target> <version>"`` of the newest version of every target under
    ``models_dir`` that takes it (none when there are no models: the stage says so itself)."""
    from rig.estimator.artifact import MODEL_JSON, list_versions

    out: dict[str, str] = {}
    root = Path(models_dir)
    for target_dir in sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []:
        versions = list_versions(target_dir)
        if not versions:
            continue
        newest = versions[-1][1]
        try:
            meta = json.loads((newest / MODEL_JSON).read_text())
            names = [str(i["name"]) for i in meta["inputs"]]
        except (OSError, ValueError, KeyError, TypeError):
            continue  # loading the version names what is wrong with it
        for name in names:
            out.setdefault(name, f"{target_dir.name} {newest.name}")
    return out
