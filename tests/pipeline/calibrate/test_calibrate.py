"""The session-calibration routine and the calibrate stage, on twin sessions never trained on."""

from __future__ import annotations

import dataclasses
import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline import calibrate
from pipeline.capture.protocols import build_timeline
from pipeline.config import compose, validate_config
from pipeline.dataset import processed_path, write_processed
from pipeline.dataset.twin import twin_session
from pipeline.evaluate import load_run_data, run_folds
from pipeline.evaluate.plots import plot_routine_length
from pipeline.evaluate.report import _routine_length_lines
from pipeline.evaluate.routine_length import fold_estimate, routine_length_metrics
from pipeline.files import routine_paths, routine_recording
from pipeline.runs import fold_dir
from pipeline.train.session_shift import mode_estimates
from rig.estimator import LiveEstimator
from rig.estimator.artifact import list_versions, sha256_file
from rig.estimator.session_calibration import ROUTINE_PHASES, SessionFit
from rig.twin import make_twin_rig
from tests.helpers.deployed import ROUTINE, SHORT, TARGETS


def test_the_routine_comes_first_and_lasts_its_length() -> None:
    typed = validate_config(compose(["protocol=sweep", *ROUTINE]))
    plain = validate_config(compose(["protocol=sweep"]))
    tl = build_timeline(typed.protocol, typed.rig.finger, 0)
    base = build_timeline(plain.protocol, plain.rig.finger, 0)
    assert [s.kind for s in tl.segments[:3]] == ["rest", "calibrate", "rest"]
    cal = tl.segments[1]
    assert tl.segments[1].end_s == pytest.approx(10.0, abs=1e-6)
    assert tl.duration_s == pytest.approx(base.duration_s + 10.0, abs=1e-6)
    inside = (tl.t_s >= cal.start_s) & (tl.t_s <= cal.end_s)
    assert tl.total_deg[inside].max() == pytest.approx(typed.rig.finger.total_angle_deg[1])


@pytest.fixture(scope="module")
def deployed(shared_deployed, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The shared models (trained leave-one-session-out on three twin sessions that began with
    the routine) copied for this module to write into; and a fourth session, never trained on,
    in its own processed folder."""
    models = tmp_path_factory.mktemp("calibrate") / "models"
    shutil.copytree(shared_deployed["models"], models)
    return {**shared_deployed, "models": models}


def _cfg(d: dict[str, Path], labels: str, processed: Path | None = None, *extra: str):
    return validate_config(compose([
        f"paths.processed={processed or d['new']}", f"paths.raw={d['root'] / 'raw'}",
        f"paths.models={d['models']}", f"paths.reports={d['models'].parent / 'reports'}",
        "session=fresh", f"labels={labels}", *ROUTINE, *extra,
    ]))  # fmt: skip


def _rmse(path: Path, rows: pd.DataFrame) -> float:
    est = LiveEstimator.load(path)
    e = est.estimate(**{n: rows[n].to_numpy(float) for n in {*est.inputs, *calibrate.SEED}})
    err = np.asarray(e.value) - rows[f"true_{est.target}"].to_numpy(float)
    return float(np.sqrt(np.nanmean(err**2)))


@pytest.mark.slow
@pytest.mark.parametrize("labels", ["camera", "none"])
def test_calibrated_artifacts_load_and_do_no_harm(deployed, labels: str) -> None:
    summary = calibrate.run(_cfg(deployed, labels))
    df = pd.read_parquet(processed_path(deployed["new"], "fresh"))
    later = df[~df["phase"].isin(ROUTINE_PHASES)]
    for target in TARGETS:
        base = list_versions(deployed["models"] / target)[-1][1]
        path = Path(summary["targets"][target]["path"])
        assert path.name == f"{base.name}-fresh-{labels}"
        est = LiveEstimator.load(path)
        assert est.calibrated and not LiveEstimator.load(base).calibrated
        block = est.artifact.meta["session_calibration"]
        assert (block["session"], block["labels"], block["base_version"]) == (
            "fresh", labels, base.name,
        )  # fmt: skip
        # Never worse than the deployed model beyond noise on the rows after the routine.
        assert _rmse(path, later) <= 1.05 * _rmse(base, later) + 0.2
        # The summary names the exact folder and its manifest, and measures the fit.
        t = summary["targets"][target]
        assert t["version"] == path.name and t["manifest_sha256"] == sha256_file(
            path / "manifest.json"
        )
        assert len(t["knots"]) == len(t["shift_at_knots"]) == len(est.calibration.knots)
        assert t["routine_rms"] is not None and t["known_rows"] > 0
        # The labels' range an estimate is checked against holds the session's own routine's.
        lo, hi = t["label_range"]
        base_lo, base_hi = LiveEstimator.load(base).output_range
        assert est.output_range == (min(base_lo, lo), max(base_hi, hi))
        # So does each input's, with the range its routine's labelled rows covered.
        assert block["input_range"] == t["input_range"] and set(t["input_range"]) == set(est.inputs)
        a = est.artifact
        for j, name in enumerate(est.inputs):
            s_lo, s_hi = t["input_range"][name]
            assert est.checked_range[j] == (min(a.train_min[j], s_lo), max(a.train_max[j], s_hi))
        if labels == "camera":
            # Bins held out of the fit: inside their 95 % interval most of the time (the
            # fixture's four-unit networks on a 10 s routine: MCP's is the lowest, about 0.8),
            # and the fit closer to the routine's labels than the deployed model.
            assert 0.75 <= t["held_out_coverage"] <= 1.0 and t["held_out_rows"] > 100
            assert t["routine_rms"] < t["base_routine_rms"]
        else:
            assert t["held_out_coverage"] is None and "rest pose only" in t["identified"]
    text = calibrate.format_summary(summary)
    assert "shift at 10 knots over 0-" in text
    if labels == "camera":
        assert "95 % coverage of held-out bins 0." in text or "bins 1.00" in text
    else:
        assert "identifies only the rest pose" in text and "held-out" not in text
    # latest still names the base version
    assert all(v[1].name.startswith("v") for v in list_versions(deployed["models"] / TARGETS[0]))
    # The report names every version folder and manifest, and the fit with its unit.
    report = Path(summary["report"])
    assert report == deployed["models"].parent / "reports" / "calibrate" / f"fresh-{labels}" / (
        "report.md"
    )
    md = report.read_text()
    for target in TARGETS:
        t = summary["targets"][target]
        assert f"| {target} | {t['base']} | {t['version']} | `{t['path']}` | " in md
        assert f"`{t['manifest_sha256']}`" in md
        cov = "-" if t["held_out_coverage"] is None else f"{t['held_out_coverage']:.3f}"
        assert (
            f"| {target} | deg | {t['known_rows']} | {t['bins']} | {t['routine_rms']:.3f} |" in md
        )
        assert f"| {cov} | {t['held_out_rows']} |" in md
    # Again without overwrite=true: refused before anything is read, nothing replaced.
    before = {p: p.stat().st_mtime_ns for p in [*report.parent.iterdir(), Path(t["path"])]}
    with pytest.raises(FileExistsError, match=f"fresh: already calibrated with labels={labels}"):
        calibrate.run(_cfg(deployed, labels))
    assert {p: p.stat().st_mtime_ns for p in before} == before


def _bad(deployed, tmp_path: Path, change) -> Path:
    df = pd.read_parquet(processed_path(deployed["new"], "fresh"))
    out = tmp_path / "bad"
    write_processed(change(df), processed_path(out, "fresh"))
    return out


@pytest.mark.slow
@pytest.mark.parametrize(
    ("change", "labels", "message"),
    [
        (lambda d: d[~d["phase"].isin(ROUTINE_PHASES[1:])], "none", "no calibration routine"),
        (lambda d: d[d["t_s"] < d.loc[d["phase"] == ROUTINE_PHASES[1], "t_s"].median()],
         "none", "interrupted"),
        (lambda d: d.assign(label_ok=False), "camera", "markers occluded"),
        (lambda d: d.assign(flexor_mm=d["flexor_mm"] * 0.3), "none", "motor stall"),
    ],
    ids=["no-routine", "interrupted", "occluded", "stall"],
)  # fmt: skip
def test_a_bad_routine_is_refused_and_nothing_is_written(
    deployed, tmp_path: Path, change, labels: str, message: str
) -> None:
    before = {p.name for p in (deployed["models"] / TARGETS[0]).iterdir()}
    with pytest.raises(calibrate.CalibrateError, match=f"fresh: .*{message}"):
        calibrate.run(_cfg(deployed, labels, _bad(deployed, tmp_path, change), "overwrite=true"))
    assert {p.name for p in (deployed["models"] / TARGETS[0]).iterdir()} == before


@pytest.mark.slow
def test_the_rig_loop_calibrates_in_memory_and_says_when_it_cannot(deployed) -> None:
    from rig.controllers.feedback.loop import EstimatorLoop

    def loop(**rig_overrides: str) -> EstimatorLoop:
        rig_cfg = validate_config(
            compose(["rig.seed=9", *(f"rig.{k}={v}" for k, v in rig_overrides.items())])
        ).rig
        ests = {
            t: LiveEstimator.load(list_versions(deployed["models"] / t)[-1][1]) for t in TARGETS
        }
        out = EstimatorLoop(rig_cfg, ests, rig=make_twin_rig(rig_cfg))
        out.start()
        return out

    ok = loop()
    assert set(ok.calibration_status.values()) == {"uncalibrated"}
    status = ok.calibrate(routine_s=8.0)
    assert status == dict.fromkeys(TARGETS, "calibrated")
    assert all(est.calibrated for est in ok.estimators.values())
    ok.stop()
    # A tendon that cannot travel (clamped here) is a stall: the estimators stay as deployed.
    stalled = loop(**{"motor.safe_travel_mm": "[-2.0,1.0]"})
    status = stalled.calibrate(routine_s=8.0)
    assert all(s.startswith("uncalibrated: motor stall") for s in status.values())
    assert not any(est.calibrated for est in stalled.estimators.values())
    stalled.stop()


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux", reason="Linux capabilities")
def test_calibrate_into_a_read_only_models_folder(deployed, tmp_path: Path) -> None:
    from tests.helpers.faults import read_only, refused, run_stage

    models = tmp_path / "models"
    shutil.copytree(deployed["models"], models)
    before = sorted(str(p) for p in models.rglob("*"))
    read_only(models)
    try:
        args = [f"paths.processed={deployed['new']}", f"paths.raw={deployed['root'] / 'raw'}",
                f"paths.models={models}", f"paths.reports={tmp_path / 'reports'}",
                "session=fresh", "labels=none", "overwrite=true", *ROUTINE]  # fmt: skip
        refused(run_stage(tmp_path, "calibrate", *args), models)
        assert sorted(str(p) for p in models.rglob("*")) == before
    finally:
        for p in [models, *models.rglob("*")]:
            if p.is_dir():
                p.chmod(0o755)


@pytest.mark.slow
def test_the_estimator_gives_the_intervals_the_report_scores(deployed) -> None:
    """The exported estimator, uncalibrated and calibrated, says the std the training's
    new-session scores (:func:`pipeline.train.session_shift.mode_estimates`) use on the same
    rows: one interval, whichever side computes it."""
    df = pd.read_parquet(processed_path(deployed["new"], "fresh"))
    later = ~df["phase"].isin(ROUTINE_PHASES).to_numpy()
    summary = calibrate.run(_cfg(deployed, "camera", None, "overwrite=true"))
    for target in TARGETS:
        base = LiveEstimator.load(list_versions(deployed["models"] / target)[-1][1])
        prior = base.session_prior
        assert prior is not None and prior.predictive() is not None
        # The deployed estimate and its weighted network std, without any session interval.
        meta = {**base.artifact.meta, "session_calibration_prior": None, "session_shift_std": 0.0}
        bare = calibrate.estimate_rows(
            LiveEstimator(dataclasses.replace(base.artifact, meta=meta)), df
        )
        pred, net_std = np.asarray(bare.value, float), np.asarray(bare.std, float)
        report = mode_estimates(df, pred, net_std, target, prior)
        adapted = LiveEstimator.load(Path(summary["targets"][target]["path"]))
        for mode, est in (("uncalibrated", base), ("camera", adapted)):
            e = calibrate.estimate_rows(est, df.loc[later])
            value, std = report[mode]
            # Same float64 formulas on the same network outputs; the routine's fit is redone
            # from the same rows on the report's side, so only rounding separates them.
            np.testing.assert_allclose(np.asarray(e.value), value, rtol=0, atol=1e-9)
            np.testing.assert_allclose(np.asarray(e.std), std, rtol=1e-9, atol=1e-9)
            assert np.all(std > net_std[later])  # the session's part is there
        # Not one constant: the uncalibrated interval follows the estimate.
        unc = report["uncalibrated"][1] ** 2 - net_std[later] ** 2
        assert np.ptp(unc) > 0.1 * np.max(unc)


def _routine_only(seed: int, session: str, length_s: float) -> pd.DataFrame:
    """A recording of seed ``seed``'s mounting holding only a routine, as ``make all`` makes."""
    overrides = [*SHORT, f"protocol.calibrate_s={length_s:g}",
                 "protocol.phases=[{kind:rest,duration_s:0.5}]"]  # fmt: skip
    return twin_session(seed, "sweep", session=routine_recording(session, length_s),
                        overrides=overrides)  # fmt: skip


@pytest.mark.slow
def test_routines_of_other_lengths_are_scored_on_the_sessions_later_rows(
    deployed, tmp_path: Path
) -> None:
    cfg = validate_config(compose([
        f"paths.processed={deployed['root'] / 'processed'}",
        f"paths.outputs={deployed['root'] / 'outputs'}", f"paths.routines={tmp_path}",
        "sessions=[twin-s1,twin-s2,twin-s3]", "routine_sessions=1", "routine_lengths_s=[5]",
    ]))  # fmt: skip
    processed = routine_paths(cfg)["processed"]
    name = routine_recording("twin-s1", 5.0)
    write_processed(_routine_only(1, "twin-s1", 5.0), processed_path(processed, name))
    run_dir = deployed["root"] / "outputs" / "cal"
    info, df = load_run_data(run_dir)
    folds = run_folds(info, df)
    rl = routine_length_metrics(cfg, run_dir, df, folds, TARGETS)
    assert rl["sessions"] == ["twin-s1"] and rl["lengths_s"] == [5.0, 10.0]
    fold = fold_dir(run_dir, "loso-twin-s1")
    later = df[(df["session"] == "twin-s1") & ~df["phase"].isin(ROUTINE_PHASES)]
    for target in TARGETS:
        # The fold's estimate as evaluate rebuilds it from the saved network is what train
        # wrote into the fold's predictions (numpy's and torch's passes: a tolerance).
        estimate, record = fold_estimate(fold, target, cfg.rig.finger)
        pred = pd.read_parquet(fold / "predictions.parquet")
        np.testing.assert_allclose(estimate(pred)[0], pred[f"pred_{target}"], rtol=1e-9)
        # The session's own 10 s routine is one more length, fitted the same way: its
        # figures are the training's new-session scores of that session.
        own = record["new_session"]
        by_mode = rl["targets"][target]
        for mode in ("camera", "none"):
            got = by_mode[mode]["10"]
            assert got["n"] == own[mode]["n"] == len(later)
            assert got["rmse_truth"] == pytest.approx(own[mode]["rmse_truth"], rel=1e-9)
            assert got["coverage"] == pytest.approx(own[mode]["coverage"], abs=1e-12)
            assert by_mode[mode]["5"]["n"] == len(later)
        # A shorter routine is another fit: the camera's labels over 3 s, not 8 s.
        assert by_mode["camera"]["5"]["rmse_truth"] != pytest.approx(
            by_mode["camera"]["10"]["rmse_truth"], rel=1e-6
        )
        assert by_mode["uncalibrated"]["5"] == by_mode["uncalibrated"]["10"]
    lines = "\n".join(_routine_length_lines(rl))
    assert "| 5 | camera |" in lines and "twin-s1" in lines
    # none reads only the routine's rest: its rows repeat at every length, so they print once.
    assert "| any | none |" in lines and "| 10 | none |" not in lines
    figures: list[str] = []
    plot_routine_length(tmp_path, rl, figures)
    assert figures == ["routine_length.png"]
    assert (tmp_path / "routine_length.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_a_recording_without_the_routine_is_refused_before_any_extraction(
    shared_twin_session, deployed, tmp_path: Path
) -> None:
    """The shared twin session has no routine: calibrate names it and extracts nothing."""
    src = shared_twin_session["root"] / "raw" / "tw.mcap"
    raw = tmp_path / "raw"
    raw.mkdir()
    shutil.copy(src, raw / "tw.mcap")
    cfg = validate_config(compose([
        f"paths.raw={raw}", f"paths.interim={tmp_path / 'interim'}",
        f"paths.processed={tmp_path / 'processed'}", f"paths.models={deployed['models']}",
        "session=tw", "labels=camera",
    ]))  # fmt: skip
    with pytest.raises(calibrate.CalibrateError, match=r"tw: the recording .* has no calibration"):
        calibrate.run(cfg)
    assert not (tmp_path / "interim").exists() and not (tmp_path / "processed").exists()


@pytest.mark.slow
def test_a_whole_recording_is_calibrated_from_its_routine_frames_alone(
    deployed, tmp_path: Path
) -> None:
    """``make calibrate`` on a recording (the routine, then a protocol) detects the markers of
    the routine's frames only, aligns in memory and writes no stage output."""
    from pipeline import capture
    from pipeline.extract import NOT_DETECTED

    raw = tmp_path / "raw"
    paths = [
        f"paths.raw={raw}",
        f"paths.interim={tmp_path / 'interim'}",
        f"paths.processed={tmp_path / 'processed'}",
        f"paths.models={deployed['models']}",
    ]
    short = ["protocol.calibrate=true", "protocol.calibrate_s=5"]  # the shortest routine
    capture.run(compose([*paths, *short, "session=whole", "rig.seed=9", "rig.camera.fps=10",
                         "protocol.phases.1.step_deg=60", "protocol.phases.1.cycles=1",
                         "capture.progress=false"]))  # fmt: skip
    cfg = validate_config(compose([*paths, *short, "session=whole", "labels=camera",
                                   f"paths.reports={tmp_path / 'reports'}",
                                   "extract.progress=false", "extract.n_jobs=1"]))  # fmt: skip
    until_ns = calibrate.require_routine(raw / "whole.mcap", "whole")
    table = calibrate.routine_table(cfg, raw / "whole.mcap", "whole", "camera")
    markers, rows = table["markers"], table["rows"]
    skipped = markers["status"] == NOT_DETECTED
    # The frames after the routine's end are kept, unlabelled and undetected ...
    assert skipped.any() and (markers.loc[skipped, "host_time_ns"] > until_ns).all()
    assert not markers.loc[skipped, "label_ok"].any()
    assert (markers.loc[~skipped, "host_time_ns"] <= until_ns).all()
    assert rows["phase"].str.startswith("sweep").any()  # ... as rows after the routine
    routine = rows["phase"].isin(ROUTINE_PHASES)
    assert rows.loc[routine, "label_ok"].mean() > 0.5
    summary = calibrate.run(cfg)
    assert summary["rows"] == int(routine.sum())
    for target in TARGETS:
        est = LiveEstimator.load(Path(summary["targets"][target]["path"]))
        assert est.artifact.meta["session_calibration"]["routine"]["recording"] == str(
            raw / "whole.mcap"
        )
    assert not (tmp_path / "interim").exists() and not (tmp_path / "processed").exists()


def test_a_fit_leaves_the_estimator_it_was_given_as_it_was(deployed) -> None:
    """``fit_target`` fits and measures the fit on its own copy: the estimator handed to it
    estimates what it did before (evaluate scores one base in every mode after fitting it)."""
    from pipeline.calibrate import estimate_rows, fit_target
    from pipeline.evaluate.deployed import routine_mask

    rows = pd.read_parquet(processed_path(deployed["new"], "fresh"))
    est = LiveEstimator.load(list_versions(deployed["models"] / TARGETS[0])[-1][1])
    before = np.asarray(estimate_rows(est, rows).value)
    fit, _ = fit_target(est, rows[routine_mask(rows)].reset_index(drop=True), "camera")
    assert est.calibration is None
    np.testing.assert_array_equal(np.asarray(estimate_rows(est, rows).value), before)
    est.adapt(SessionFit.from_json(fit))  # the fit itself does move it
    assert not np.allclose(np.asarray(estimate_rows(est, rows).value), before, equal_nan=True)


def test_an_input_the_routine_checked_is_not_flagged_beyond_training(deployed) -> None:
    """A calibrated version records where its routine's labelled rows took each input, and
    its validity widens to that: the value and std are the same, only the flag moves."""
    import dataclasses

    from pipeline.calibrate import estimate_rows, fit_target
    from pipeline.evaluate.deployed import routine_mask
    from rig.estimator.artifact import ArtifactError

    rows = pd.read_parquet(processed_path(deployed["new"], "fresh"))
    routine = rows[routine_mask(rows)].reset_index(drop=True)
    base = LiveEstimator.load(list_versions(deployed["models"] / "theta_total_deg")[-1][1])
    fit, figures = fit_target(base, routine, "camera")
    ok = routine["label_ok"].astype(bool).to_numpy()
    for name, (lo, hi) in figures["input_range"].items():
        v = routine[name].to_numpy(float)[ok]
        assert (lo, hi) == (round(v.min(), 4), round(v.max(), 4))
    assert set(figures["input_range"]) == set(base.inputs)
    # One input taken past the training range and the routine's by a fifth of the training
    # span, on rows after the routine.
    j = base.inputs.index("flexor_stretch_mm")
    span = base.artifact.train_max[j] - base.artifact.train_min[j]
    top = max(base.artifact.train_max[j], figures["input_range"]["flexor_stretch_mm"][1])
    beyond = float(top + 0.2 * span)
    later = rows[~routine_mask(rows)].head(50).assign(flexor_stretch_mm=beyond)
    cal = {"labels": "camera", "fit": fit, "label_range": figures["label_range"]}

    def calibrated(input_range):
        meta = {**base.artifact.meta, "session_calibration": {**cal, "input_range": input_range}}
        return LiveEstimator(dataclasses.replace(base.artifact, meta=meta))

    narrow = calibrated(figures["input_range"])
    wide = calibrated({**figures["input_range"], "flexor_stretch_mm": [0.0, beyond]})
    e_narrow, e_wide = estimate_rows(narrow, later), estimate_rows(wide, later)
    np.testing.assert_allclose(e_wide.value, e_narrow.value, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(e_wide.std, e_narrow.std, rtol=1e-12, atol=1e-12)
    assert not np.any(e_narrow.valid)
    assert all("flexor_stretch_mm" in r for r in np.asarray(e_narrow.reason))
    assert not any("flexor_stretch_mm" in r for r in np.asarray(e_wide.reason))
    # The scalar path agrees with the rows' path.
    one = {n: float(later[n].iloc[0]) for n in wide.reads}
    assert "flexor_stretch_mm" not in wide.estimate(**one).reason
    assert "flexor_stretch_mm" in narrow.estimate(**one).reason
    # A range that is not one is refused at load, naming the key.
    for bad in ({"no_such_input": [0, 1]}, {"flexor_stretch_mm": [2.0, 1.0]},
                {"flexor_stretch_mm": [0.0, float("nan")]}, [0.0, 1.0]):  # fmt: skip
        with pytest.raises(ArtifactError, match=r"session_calibration\.input_range"):
            calibrated(bad)
