"""Export and evaluate refuse a run that learned from values the rig cannot produce.

The run is trained outside ``make train`` (:func:`tests.helpers.run_fixture.make_run`), as a
run trained before the checks or with an ``allow_*`` switch was, on sessions whose total-angle
labels are 1e6 deg on every fifth row.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import pytest

from pipeline import evaluate, export
from pipeline.config import compose
from pipeline.dataset import processed_path, write_processed
from pipeline.validation import TableValueError
from rig.estimator.artifact import list_versions
from tests.helpers.run_fixture import RunFixture, make_run, twin_like_session

ALLOW = ["validation.allow_out_of_range=true", "validation.allow_label_sum_mismatch=true"]


@pytest.fixture(scope="module")
def forged_run(tmp_path_factory: pytest.TempPathFactory) -> RunFixture:
    root = tmp_path_factory.mktemp("forged")
    df = twin_like_session("s1", 160, seed=100)
    df.loc[df.index[::5], "theta_total_deg"] = 1e6
    write_processed(df, processed_path(root / "processed", "s1"))
    return make_run(root, epochs=10, write_metrics=False)


@pytest.fixture
def forged(forged_run: RunFixture, tmp_path: Path) -> RunFixture:
    """A private copy of the run: its recorded files moved with it, their hashes kept."""
    shutil.copytree(forged_run.root, tmp_path, dirs_exist_ok=True)
    run_json = tmp_path / "outputs" / forged_run.run / "run.json"
    run_json.write_text(run_json.read_text().replace(str(forged_run.root), str(tmp_path)))
    return forged_run.moved(tmp_path)


def test_export_names_the_session_row_and_column_of_its_training_file(
    forged: RunFixture,
) -> None:
    with pytest.raises(
        TableValueError,
        match=r"s1\.parquet: session 's1', row 0 \(frame 0\): label theta_total_deg = 1e\+06 "
        r"deg is outside \[-15, 250\] deg .*validation\.allow_out_of_range=true",
    ):
        export.run(compose(forged.overrides()))
    assert not forged.models_dir.exists() or not any(forged.models_dir.rglob("manifest.json"))


def test_without_its_files_export_refuses_the_range_it_would_seal(forged: RunFixture) -> None:
    processed_path(forged.processed_dir, "s1").unlink()
    with pytest.raises(
        TableValueError,
        match=r"deploy/theta_total_deg\.npz: theta_total_deg was trained on \[.*, 1e\+06\], "
        r"outside \[-15, 250\] deg",
    ):
        export.run(compose(forged.overrides()))


def test_the_switches_let_export_seal_it_with_a_warning(forged: RunFixture, caplog) -> None:
    with caplog.at_level(logging.WARNING, logger="pipeline.validation"):
        summary = export.run(compose([*forged.overrides(), *ALLOW]))
    assert [m["target"] for m in summary["models"]] == ["theta_total_deg"]
    assert list_versions(forged.models_dir / "theta_total_deg")
    assert any(
        "accepted: validation.allow_out_of_range=true" in r.getMessage() for r in caplog.records
    )


def test_evaluate_refuses_the_run_before_any_fit(forged: RunFixture) -> None:
    cfg = compose([*forged.overrides(), f"run={forged.run}", "train.progress=false"])
    with pytest.raises(TableValueError, match=r"s1\.parquet: session 's1', row 0 \(frame 0\)"):
        evaluate.run(cfg)
    assert not (forged.reports_dir / forged.run).exists()
