"""make models: the listing, one version in detail, two side by side, damaged ones flagged."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline import export
from pipeline import models as make_models
from pipeline.calibrate import estimate_rows, write_adapted
from pipeline.config import compose
from pipeline.dataset import processed_path, write_processed
from rig.estimator import LiveEstimator
from rig.estimator.session_calibration import SessionPrior, fit_session
from tests.helpers.run_fixture import RunFixture, make_run, twin_like_session


@pytest.fixture(scope="module")
def fx(tmp_path_factory: pytest.TempPathFactory) -> RunFixture:
    """v1 from run-a; v2 from run-b, trained with more hidden units on the same sessions; and
    v2 calibrated on the routine of a session mounted 6 deg off (:func:`_calibrate_fresh`)."""
    root = tmp_path_factory.mktemp("models")
    a = make_run(root, run="run-a", epochs=10, created="2026-01-01T00:00:00+00:00")
    export.run(compose(a.overrides()))
    b = make_run(root, run="run-b", hidden_units=5, epochs=10, created="2026-01-02T00:00:00+00:00")
    metrics = b.reports_dir / "run-b" / "metrics.json"
    data = json.loads(metrics.read_text())
    data["methods"]["model"]["theta_total_deg"]["loso"]["labels"]["rmse"] = 4.25
    metrics.write_text(json.dumps(data))
    export.run(compose(b.overrides()))
    _calibrate_fresh(b.models_dir / "theta_total_deg" / "v2", root / "sessions" / "fresh")
    return b


#: How far the fresh session's mounting moves the total angle, deg.
OFFSET_DEG = 6.0


def _calibrate_fresh(base: Path, folder: Path) -> Path:
    """A session whose every angle reads ``OFFSET_DEG`` more than the model says: its routine
    (the first 150 rows) fitted by the real session update, under a prior made here (the
    fixture's run has none), and written as ``v2-fresh-camera``."""
    df = twin_like_session("fresh", 450, seed=7)
    for col in ("theta_total_deg", "true_theta_total_deg"):
        df[col] = df[col] + OFFSET_DEG
    df["phase"] = ["rest[0]"] * 20 + ["calibrate[1]"] * 130 + ["random"] * 300
    path = processed_path(folder, "fresh")
    write_processed(df, path)
    routine = df.iloc[:150]
    est = LiveEstimator.load(base)
    value = np.asarray(estimate_rows(est, routine).value, np.float64)
    prior = SessionPrior(
        knots=tuple(np.linspace(0.0, 220.0, 8)), curve_sd=8.0, direction_sd=0.5, bin_width=5.0,
        residual_sd={"camera": 0.5, "uncalibrated": 8.0},
    )  # fmt: skip
    known = routine["theta_total_deg"].to_numpy(np.float64)
    direction = routine["direction"].to_numpy(np.float64)
    fit = fit_session(value, known, prior, "camera", direction)
    info = {"rows": 150, "t_s": [0.0, float(routine["t_s"].max())], "processed_file": str(path)}
    calibrated, _ = fit.apply(value, 0.0, direction)
    figures = {"routine_rms": float(np.sqrt(np.mean((calibrated - known) ** 2)))}
    return write_adapted(base, "fresh", "camera", fit.to_json(), info, figures)


def test_list_shows_every_version_with_headline_figures(fx: RunFixture) -> None:
    rows = make_models.list_models(fx.models_dir)
    assert [(r["target"], r["version"], r["status"]) for r in rows] == [
        ("theta_total_deg", "v1", "ok"),
        ("theta_total_deg", "v2", "ok"),
        ("theta_total_deg", "v2-fresh-camera", "ok"),
    ]
    headline = dict(rows[1]["headline"])
    assert rows[1]["run"] == "run-b" and headline["unseen session: RMSE vs labels"] == 4.25
    assert not any("random" in k for k in headline)  # the sessions trained on are no headline
    text = make_models.format_list(rows, fx.models_dir)
    assert "unseen session: RMSE vs labels 4.25" in text and "run run-a" in text


def test_list_groups_calibrated_versions_by_session(fx: RunFixture) -> None:
    rows = make_models.list_models(fx.models_dir)
    cal = rows[2]["calibration"]
    assert (cal["session"], cal["labels"], cal["base_version"], cal["routine_rows"]) == (
        "fresh", "camera", "v2", 150,
    )  # fmt: skip
    assert cal["routine_s"] == pytest.approx(149 / 30.0) and cal["bins"] > 0
    assert rows[0]["calibration"] is None and rows[1]["calibration"] is None
    lines = make_models.format_list(rows, fx.models_dir).splitlines()
    at = lines.index("  session fresh (calibrated versions)")
    line = lines[at + 1]
    assert line.split()[0] == "theta_total_deg/v2-fresh-camera"
    assert "labels camera; routine 5.0 s (150 rows); fit " in line and line.endswith("base v2")
    block = json.loads(
        (fx.models_dir / "theta_total_deg" / "v2-fresh-camera" / "model.json").read_text()
    )
    assert f"routine rms {block['session_calibration']['figures']['routine_rms']:.3g} deg" in line


def test_show_one_version(fx: RunFixture) -> None:
    text = make_models.show_model(make_models.resolve_ref(fx.models_dir, "theta_total_deg"))
    assert text.startswith("theta_total_deg v2") and "verified" in text
    assert "flexor_mm" in text and "trained on" in text and "unseen session: RMSE" in text
    assert "5 hidden tanh units" in text and "run run-b" in text
    assert "session calibration: none (a base version)" in text


def test_show_prints_the_calibration(fx: RunFixture) -> None:
    text = make_models.show_model(
        make_models.resolve_ref(fx.models_dir, "theta_total_deg/v2-fresh-camera")
    )
    assert text.startswith("theta_total_deg v2-fresh-camera")
    assert (
        "session calibration: session fresh, labels camera, base v2 (its manifest matches "
        "the one on disk)" in text
    )
    curve = next(line for line in text.splitlines() if "session curve at the knots" in line)
    shifts = [float(part.split(": ")[1]) for part in curve.split("]: ")[1].split(", ")]
    fit = json.loads(
        (fx.models_dir / "theta_total_deg" / "v2-fresh-camera" / "model.json").read_text()
    )["session_calibration"]["fit"]
    assert shifts == pytest.approx(fit["weights"][:8], rel=5e-3, abs=5e-3)
    assert np.mean(shifts) > 0.5 * OFFSET_DEG  # the session reads more than the model says


def _figure(text: str, label: str) -> list[float]:
    line = next(line for line in text.splitlines() if line.strip().startswith(label))
    return [float(v) for v in line.split()[-2:]]


def test_compare_a_base_with_its_calibration_on_the_sessions_later_rows(fx: RunFixture) -> None:
    base = make_models.resolve_ref(fx.models_dir, "theta_total_deg/v2")
    cal = make_models.resolve_ref(fx.models_dir, "v2-fresh-camera", like=base)
    text = make_models.compare_models(base, cal)
    assert "on its rows after the routine (300 rows, 300 labelled;" in text
    before, after = _figure(text, "RMSE vs truth")
    assert before > OFFSET_DEG - 2.0 and after < 0.5 * before  # the offset is taken out
    assert _figure(text, "RMSE vs labels")[1] < 0.5 * _figure(text, "RMSE vs labels")[0]
    assert "evaluation of the training run (the same for both)" in text


def test_compare_says_when_the_sessions_rows_are_gone(fx: RunFixture, tmp_path: Path) -> None:
    import shutil

    dst = tmp_path / "models"
    shutil.copytree(fx.models_dir, dst)
    (fx.root / "sessions" / "fresh" / "fresh.parquet").rename(tmp_path / "moved.parquet")
    try:
        text = make_models.compare_models(
            dst / "theta_total_deg" / "v2", dst / "theta_total_deg" / "v2-fresh-camera"
        )
    finally:
        (tmp_path / "moved.parquet").rename(fx.root / "sessions" / "fresh" / "fresh.parquet")
    assert "no rows of session fresh after its routine on disk (looked in " in text


def test_compare_shows_metrics_side_by_side_and_the_config_diff(fx: RunFixture) -> None:
    a = make_models.resolve_ref(fx.models_dir, "theta_total_deg/v1")
    b = make_models.resolve_ref(fx.models_dir, "v2", like=a)
    text = make_models.compare_models(a, b)
    assert "theta_total_deg/v1" in text and "theta_total_deg/v2" in text
    loso = next(line for line in text.splitlines() if "unseen session: RMSE vs labels" in line)
    assert loso.split()[-1] == "4.25"
    assert "model.hidden_units: 4 -> 5" in text
    assert "training files: identical" in text


def test_a_damaged_version_is_listed_as_refused(fx: RunFixture, tmp_path: Path) -> None:
    import shutil

    dst = tmp_path / "models"
    shutil.copytree(fx.models_dir, dst)
    card = dst / "theta_total_deg" / "v1" / "card.md"
    card.write_text(card.read_text() + "edited\n")
    rows = make_models.list_models(dst)
    assert rows[0]["status"].startswith("REFUSED") and "card.md" in rows[0]["status"]
    assert rows[1]["status"] == "ok"
    with pytest.raises(make_models.ModelRefused, match=r"theta_total_deg/v1: REFUSED: .*card\.md"):
        make_models.run(compose([f"paths.models={dst}", "models.show=theta_total_deg/v1"]))


def test_make_models_command_line(fx: RunFixture, tmp_path: Path) -> None:
    def cli(*overrides: str) -> str:
        cfg = compose([f"paths.models={fx.models_dir}", *overrides])
        return make_models.format_summary(make_models.run(cfg))

    assert "theta_total_deg" in cli() and "v2" in cli()
    assert "config diff" in cli("models.compare=[theta_total_deg/v1,v2]")
    assert cli("models.show=theta_total_deg/latest").startswith("theta_total_deg v2")
    with pytest.raises(ValueError, match=r"models\.compare: two references, got 1"):
        cli("models.compare=[theta_total_deg/v1]")
    none = tmp_path / "none"
    assert cli(f"paths.models={none}") == f"{none}: no exported models (run `make export`)"


def test_headlines_are_the_new_mounting_figures_of_what_evaluate_writes() -> None:
    from pipeline.export.model_card import headline_metrics

    model = {"random": {"labels": {"rmse": 0.9}}, "loso": {"labels": {"rmse": 5.7}}}
    evaluation = {
        "methods": {"model": {"theta_total_deg": model, "force_n": {"loso": {"labels": {}}}}},
        "new_session": {"theta_total_deg": {"camera": {"rmse_truth": 0.7, "coverage": 0.95}}},
    }
    assert headline_metrics(evaluation, "theta_total_deg") == [
        ("unseen session: RMSE vs labels", 5.7),
        ("new session, after the camera routine: RMSE vs truth", 0.7),
        ("new session, after the camera routine: 95 % coverage", 0.95),
    ]
    # Only without an unseen-session or new-session figure does the random split stand in.
    only_random = {"methods": {"model": {"theta_total_deg": {"random": model["random"]}}}}
    assert headline_metrics(only_random, "theta_total_deg") == [
        ("random split of the sessions: RMSE vs labels", 0.9)
    ]
    assert headline_metrics(evaluation, "force_n") == []
    assert headline_metrics({"status": "ok"}, "force_n") == [] == headline_metrics(None, "x")


@pytest.mark.slow
def test_make_models_on_a_real_calibration(shared_deployed: dict, tmp_path: Path) -> None:
    """``make calibrate`` on a twin session never trained on, then the listing and compare:
    the figures compare prints are the estimators' own on that session's rows after the
    routine, computed here a second way."""
    import shutil

    import pandas as pd

    from pipeline import calibrate
    from pipeline.config import validate_config
    from rig.estimator.session_calibration import ROUTINE_PHASES
    from tests.helpers.deployed import ROUTINE, TARGETS

    models = tmp_path / "models"
    shutil.copytree(shared_deployed["models"], models)
    new = shared_deployed["new"]
    calibrate.run(validate_config(compose([
        f"paths.processed={new}", f"paths.raw={tmp_path / 'raw'}", f"paths.models={models}",
        f"paths.reports={tmp_path / 'reports'}", "session=fresh", "labels=camera", *ROUTINE,
    ])))  # fmt: skip
    rows = make_models.list_models(models)
    cal = [r for r in rows if r["calibration"]]
    assert {(r["target"], r["version"]) for r in cal} == {
        (target, "v1-fresh-camera") for target in TARGETS
    }
    assert all(0.0 < r["calibration"]["held_out_coverage"] <= 1.0 for r in cal)
    text = make_models.compare_models(
        models / "theta_total_deg" / "v1", models / "theta_total_deg" / "v1-fresh-camera"
    )
    df = pd.read_parquet(new / "fresh.parquet")
    later = df[~df["phase"].astype(str).isin(ROUTINE_PHASES)]
    assert f"on its rows after the routine ({len(later)} rows, " in text
    for i, version in enumerate(("v1", "v1-fresh-camera")):
        est = LiveEstimator.load(models / "theta_total_deg" / version)
        value = np.asarray(estimate_rows(est, later).value, np.float64)
        rmse = float(np.sqrt(np.nanmean((value - later["true_theta_total_deg"]) ** 2)))
        assert _figure(text, "RMSE vs truth")[i] == pytest.approx(rmse, rel=1e-3)
