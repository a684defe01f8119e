"""Values the rig cannot produce are refused at every door, naming the session, row and column.

The tables are the twin's (``twin_processed``, and the captured, extracted and aligned
``shared_twin_session``), each changed in one way a careless user or a broken sensor would.
"""

from __future__ import annotations

import logging
import re
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline import calibrate, train
from pipeline.cli import run_cli, user_errors
from pipeline.config import compose, validate_config
from pipeline.dataset import DatasetError, read_processed
from pipeline.evaluate import load_run_data
from pipeline.export.inputs import check_run_inputs
from pipeline.validation import (
    SWITCHES,
    TableValueError,
    check_table,
    find_violations,
    limits_of,
)

CFG = validate_config(compose([]))
LIMITS = limits_of(CFG)

#: A tiny model so a fit takes a fraction of a second (as TINY in tests/helpers/settings.py).
TINY = [
    "model.targets=[theta_total_deg]",
    "model.features=[flexor_mm,extensor_mm,intensity_ratio]",
    "model.hidden_units=2",
    "model.n_restarts=1",
    "model.epochs=5",
    "model.train_stride=4",
    "model.prior=none",
    "model.per_target={}",
    "train.n_jobs=1",
    "train.progress=false",
    "split=random",
]


@pytest.fixture(scope="module")
def table(twin_processed: Path) -> pd.DataFrame:
    return read_processed(twin_processed / "twin-s1.parquet")


def _labelled(df: pd.DataFrame) -> np.ndarray:
    return np.flatnonzero(df["label_ok"].to_numpy(bool))


def _every_fifth_total_1e6(df: pd.DataFrame) -> pd.DataFrame:
    df.loc[df.index[::5], "theta_total_deg"] = 1e6
    return df


def _labels_times_1000(df: pd.DataFrame) -> pd.DataFrame:
    for c in ("theta_dip_deg", "theta_pip_deg", "theta_mcp_deg", "theta_total_deg"):
        df[c] = df[c] * 1000
    return df


def _force(df: pd.DataFrame) -> pd.DataFrame:
    df.loc[17, "force_n"] = -50.0
    return df


def _travel(df: pd.DataFrame) -> pd.DataFrame:
    df.loc[23, "extensor_mm"] = 25.0
    return df


def _total_off_by_30(df: pd.DataFrame) -> pd.DataFrame:
    i = _labelled(df)[3]
    df.loc[i, "theta_total_deg"] += 30.0
    return df


def _duplicated(df: pd.DataFrame) -> pd.DataFrame:
    copies = df.iloc[100:103].assign(frame=df["frame"].max() + 1 + np.arange(3))
    return pd.concat([df, copies], ignore_index=True)


def _photodiode(df: pd.DataFrame) -> pd.DataFrame:
    df.loc[5, "photodiode_v"] = 7.5  # above the ADC's 5 V reference
    return df


#: (change, kind, the message after the file name).
CASES: list[tuple[Callable[[pd.DataFrame], pd.DataFrame], str, str]] = [
    (
        _every_fifth_total_1e6,
        "out_of_range",
        r"session 'twin-s1', row \d+ \(frame \d+\): label theta_total_deg = 1e\+06 deg is "
        r"outside \[-15, 250\] deg \(the hard stops' sum",
    ),
    (
        _labels_times_1000,
        "out_of_range",
        r"session 'twin-s1', row \d+ \(frame \d+\): label theta_dip_deg = .* is outside "
        r"\[-5, 85\] deg \(rig\.finger\.hard_stops_deg\.dip",
    ),
    (
        _force,
        "out_of_range",
        r"session 'twin-s1', row 17 \(frame 17\): reading force_n = -50 N is outside \[0, ",
    ),
    (
        _travel,
        "out_of_range",
        r"row 23 \(frame 23\): reading extensor_mm = 25 mm is outside \[-2\.5, 14\.5\] mm "
        r"\(rig\.motor\.safe_travel_mm",
    ),
    (_photodiode, "out_of_range", r"row 5 \(frame 5\): reading photodiode_v = 7\.5 V"),
    (
        _total_off_by_30,
        "label_sum",
        r"row \d+ \(frame \d+\): label theta_total_deg = .* differs from DIP \+ PIP \+ MCP = "
        r".* by 30 deg, more than rig\.camera\.label_sum_tolerance_deg = 0\.05 \(1 such rows\)",
    ),
    (
        _duplicated,
        "duplicate_rows",
        r"row 1803 \(frame 1803\): the same values as row 100 under another frame number "
        r"\(3 such rows\)",
    ),
    (
        lambda df: df.assign(flexor_mm=2.5),
        "constant_input",
        r"session 'twin-s1': column 'flexor_mm' is constant \(2\.5\) over all 1803 rows",
    ),
    (
        lambda df: df.iloc[:1],
        "few_rows",
        r"session 'twin-s1': 1 row, at least 10 are needed \(validation\.min_rows\)",
    ),
    (
        lambda df: df.assign(label_ok=False),
        "unlabelled",
        r"session 'twin-s1': no camera-labelled frame .*`make markers-tune",
    ),
    (
        lambda df: df.assign(intensity_ratio=np.where(df.index == 9, np.nan, df.intensity_ratio)),
        "not_finite",
        r"session 'twin-s1', row 9 \(frame 9\): column 'intensity_ratio' is NaN \(1 such",
    ),
    (lambda df: df.iloc[:0], "empty", r"the table is empty \(0 rows\)"),
]
IDS = [
    "total-1e6",
    "labels-x1000",
    "force-negative",
    "travel",
    "photodiode",
    "total-not-sum",
    "duplicated",
    "constant",
    "one-row",
    "unlabelled",
    "nan",
    "empty",
]


def test_twin_sessions_pass_every_check(twin_processed: Path, shared_twin_session) -> None:
    # The fast twin sessions, and one captured, extracted and aligned as a user's is.
    paths = [*sorted(twin_processed.glob("*.parquet"))]
    paths.append(Path(shared_twin_session["cfg"].paths.processed) / "tw.parquet")
    for path in paths:
        df = read_processed(path)
        assert find_violations(df, str(path), LIMITS, need_labels=True) == []


@pytest.mark.parametrize(("change", "kind", "message"), CASES, ids=IDS)
def test_each_violation_names_the_session_row_and_column(
    table: pd.DataFrame, change, kind: str, message: str
) -> None:
    df = change(table.copy())
    found = find_violations(df, "f.parquet", LIMITS, need_labels=True)
    assert kind in {v.kind for v in found}
    v = next(v for v in found if v.kind == kind)
    assert v.message.startswith("f.parquet: ")
    assert re.search(message, v.message), v.message


@pytest.mark.parametrize(("change", "kind", "message"), CASES, ids=IDS)
def test_a_switch_turns_its_refusal_into_a_warning(
    table: pd.DataFrame, change, kind: str, message: str, caplog
) -> None:
    df = change(table.copy())
    switch = SWITCHES[kind]
    with pytest.raises(TableValueError, match=message) as refused:
        check_table(df, "f.parquet", LIMITS, {}, need_labels=True)
    if switch is None:  # no stage can use it: refused whatever the switches say
        assert "validation." not in str(refused.value)
        everything = {s: True for s in SWITCHES.values() if s}
        with pytest.raises(TableValueError, match=message):
            check_table(df, "f.parquet", LIMITS, everything, need_labels=True)
        return
    assert str(refused.value).endswith(f"pass validation.{switch}=true to accept it")
    allow = {s: True for s in SWITCHES.values() if s}
    with caplog.at_level(logging.WARNING, logger="pipeline.validation"):
        warnings = check_table(df, "f.parquet", LIMITS, allow, need_labels=True)
    assert any(f"(accepted: validation.{switch}=true)" in w for w in warnings)
    assert any(f"validation.{switch}=true" in r.getMessage() for r in caplog.records)


def test_an_unlabelled_session_is_fine_when_no_angle_is_learned(table: pd.DataFrame) -> None:
    df = table.assign(label_ok=False)
    assert find_violations(df, "f.parquet", LIMITS, need_labels=False) == []


def _processed_copy(src: Path, dst: Path, change, name: str = "twin-s2") -> Path:
    dst.mkdir(parents=True)
    for p in src.glob("*.parquet"):
        shutil.copy(p, dst / p.name)
    path = dst / f"{name}.parquet"
    change(pd.read_parquet(path)).to_parquet(path, index=False)
    return dst


def _train_cfg(processed: Path, outputs: Path, *extra: str):
    return compose([f"paths.processed={processed}", f"paths.outputs={outputs}", *TINY, *extra])


def test_train_refuses_impossible_labels_and_the_switches_accept_them(
    twin_processed: Path, tmp_path: Path, caplog
) -> None:
    data = _processed_copy(twin_processed, tmp_path / "data", _every_fifth_total_1e6)
    out = tmp_path / "outputs"
    with pytest.raises(
        TableValueError,
        match=r"twin-s2\.parquet: session 'twin-s2', row \d+ \(frame \d+\): label "
        r"theta_total_deg = 1e\+06 deg .*validation\.allow_out_of_range=true",
    ):
        train.run(_train_cfg(data, out, "run=bad", "session=twin-s2"))
    assert not out.exists() or not any(out.iterdir())
    allow = ["validation.allow_out_of_range=true", "validation.allow_label_sum_mismatch=true"]
    with caplog.at_level(logging.WARNING, logger="pipeline.validation"):
        summary = train.run(_train_cfg(data, out, "run=ok", "session=twin-s2", *allow))
    assert Path(summary["out_dir"]).is_dir()
    assert any("1e+06 deg" in r.getMessage() for r in caplog.records)
    # Evaluate and export of that run accept what it was trained with (its recorded switches),
    # without the switches on their own command line.
    caplog.clear()
    plain = validate_config(_train_cfg(data, out, "run=ok", "session=twin-s2"))
    with caplog.at_level(logging.WARNING, logger="pipeline.validation"):
        info, df = load_run_data(Path(summary["out_dir"]), plain)
        check_run_inputs(plain, Path(summary["out_dir"]), info, info["targets"])
    assert (df["theta_total_deg"] == 1e6).any()
    accepted = [r.getMessage() for r in caplog.records]
    assert any("(accepted: validation.allow_out_of_range=true)" in m for m in accepted)


def test_train_refuses_a_session_without_labels_pointing_at_markers_tune(
    twin_processed: Path, tmp_path: Path
) -> None:
    data = _processed_copy(twin_processed, tmp_path / "data", lambda d: d.assign(label_ok=False))
    with pytest.raises(
        TableValueError,
        match=r"twin-s2\.parquet: session 'twin-s2': no camera-labelled frame \(label_ok is "
        r"false on all \d+ rows\); tune the marker thresholds .*make markers-tune",
    ):
        train.run(_train_cfg(data, tmp_path / "outputs", "run=bad"))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (_force, r"row 17 \(frame 17\): reading force_n = -50 N"),
        (lambda d: d.assign(flexor_mm=1.25), r"column 'flexor_mm' is constant"),
        (lambda d: d.iloc[:1], r"1 row, at least 10 are needed"),
        (_duplicated, r"the same values as row 100 under another frame number"),
    ],
    ids=["force", "constant", "one-row", "duplicated"],
)
def test_train_refuses_readings_no_rig_gives(
    twin_processed: Path, tmp_path: Path, change, message: str
) -> None:
    data = _processed_copy(twin_processed, tmp_path / "data", change)
    with pytest.raises(TableValueError, match=r"twin-s2\.parquet: session 'twin-s2'.*" + message):
        train.run(_train_cfg(data, tmp_path / "outputs", "run=bad"))


def _calibrate_line(processed: Path, tmp_path: Path, capsys, models: Path | None = None) -> str:
    args = [
        f"paths.processed={processed}",
        f"paths.raw={tmp_path / 'raw'}",  # no recording: the processed table is what is read
        f"paths.models={models or tmp_path / 'models'}",
        f"paths.reports={tmp_path / 'reports'}",
        "session=twin-s2",
        "labels=none",
    ]
    with pytest.raises(SystemExit) as info:
        run_cli(lambda: user_errors(calibrate.run)(compose(args)), args)
    err = capsys.readouterr().err
    assert info.value.code == 1
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err.strip()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            lambda d: d.drop(columns=["extensor_mm"]),
            r"column 'extensor_mm' is missing",
        ),
        (
            lambda d: d.assign(flexor_mm=np.nan),
            r"session 'twin-s2', row 0 \(frame 0\): column 'flexor_mm' is NaN \(1803 such rows\)",
        ),
        (lambda d: d.iloc[:0], r"the table is empty \(0 rows\)"),
        (lambda d: pd.DataFrame(), r"the table is empty \(0 rows\)"),
        (_labels_times_1000, r"label theta_dip_deg = .* is outside \[-5, 85\] deg"),
        (_force, r"row 17 \(frame 17\): reading force_n = -50 N"),
    ],
    ids=["missing-column", "nan", "empty", "empty-no-columns", "labels-x1000", "force"],
)
def test_calibrate_names_the_session_file_and_column_in_one_line(
    twin_processed: Path, tmp_path: Path, capsys, change, message: str
) -> None:
    data = _processed_copy(twin_processed, tmp_path / "data", change)
    line = _calibrate_line(data, tmp_path, capsys)
    assert line.startswith(f"error: twin-s2: {data / 'twin-s2.parquet'}: "), line
    assert line.count(str(data / "twin-s2.parquet")) == 1, line  # said once
    assert re.search(message, line), line
    assert "stall" not in line and "no calibration routine" not in line
    assert not (tmp_path / "models").exists()


def test_calibrate_names_a_column_the_models_need_that_the_table_lacks(
    twin_processed: Path, shipped_models: Path, tmp_path: Path, capsys
) -> None:
    models = shipped_models / "models"
    before = sorted(p.relative_to(models) for p in models.rglob("*"))
    data = _processed_copy(
        twin_processed, tmp_path / "data", lambda d: d.drop(columns=["flexor_stretch_mm"])
    )
    line = _calibrate_line(data, tmp_path, capsys, models)
    assert re.fullmatch(
        rf"error: twin-s2: {re.escape(str(data / 'twin-s2.parquet'))}: column "
        r"'flexor_stretch_mm' is missing \(an input of \w+ v\d+\)",
        line,
    ), line
    assert sorted(p.relative_to(models) for p in models.rglob("*")) == before


def test_dataset_errors_are_value_errors() -> None:
    # The command line turns these into one `error:` line (pipeline.cli.USER_ERRORS).
    assert issubclass(TableValueError, DatasetError) and issubclass(DatasetError, ValueError)
