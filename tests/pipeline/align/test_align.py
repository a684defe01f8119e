"""The align stage on a real twin capture: timing against truth, the schema, features, bad input."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline import align, train
from pipeline.align import AlignError, align_recording
from pipeline.config import compose, validate_config
from pipeline.dataset import COLUMNS, TRUTH_COLUMNS, read_processed
from pipeline.recording import read_recording
from rig import features
from rig.config import default_rig
from tests.helpers.settings import TINY
from tests.helpers.twin_session import SESSION, overrides

pytestmark = pytest.mark.slow  # one real twin capture (~10 s), shared with test_extract


@pytest.fixture(scope="module")
def session(shared_twin_session) -> dict:
    return shared_twin_session


@pytest.fixture(scope="module")
def rows(session) -> pd.DataFrame:
    return read_processed(Path(session["root"]) / "processed" / f"{SESSION}.parquet")


@pytest.fixture(scope="module")
def rec(session):
    return read_recording(Path(session["root"]) / "raw" / f"{SESSION}.mcap")


def test_exposure_and_board_times_within_1ms_of_truth(session) -> None:
    report = session["align"]
    timing = report["truth_timing_error"]
    assert timing["frame_exposure"]["n"] == session["capture"]["frames"]
    assert timing["frame_exposure"]["max_ms"] < 1.0
    assert timing["board_sample"]["n"] == session["capture"]["board_samples"]
    assert timing["board_sample"]["max_ms"] < 1.0
    # The clocks the twin drew, found again: the board's reboot, both wraps, the drift.
    clocks = report["clocks"]
    assert len(clocks["board"]["resets"]) == 1 and clocks["board"]["wraps"] == 1
    assert clocks["motors"]["wraps"] == 1 and clocks["motors"]["resets"] == []
    assert clocks["camera"]["resets"] == [] and clocks["stage"]["resets"] == []


def test_fitted_drift_matches_the_twin(session, rec) -> None:
    truth = rec.truth[rec.truth["source"] == "session"].iloc[0]
    drift = session["align"]["clocks"]["board"]["drift_ppm"]
    assert drift == pytest.approx(truth["board_clock"]["drift_ppm"], abs=10.0)
    reset = rec.truth[rec.truth["source"] == "board_reset"]
    assert len(reset) == 1  # the twin did reboot the board once


def test_dataset_schema_and_truth_columns(rows, session) -> None:
    assert list(rows.columns[: len(COLUMNS) + len(TRUTH_COLUMNS)]) == [*COLUMNS, *TRUTH_COLUMNS]
    assert len(rows) == session["capture"]["frames"]  # nothing dropped on a clean capture
    assert (rows["session"] == SESSION).all()
    assert rows["t_s"].iloc[0] == 0.0 and np.all(np.diff(rows["t_s"]) > 0)
    assert np.median(np.diff(rows["t_s"])) == pytest.approx(1 / 30, rel=1e-3)
    feats = ["flexor_mm", "extensor_mm", "intensity_ratio", "photodiode_v", "force_n"]
    assert np.isfinite(rows[feats].to_numpy()).all()
    assert set(rows["phase"]) == {"rest[0]", "sweep[1]", "press[2]"}
    d = rows["direction"].to_numpy()
    assert np.all(np.abs(d) <= 1) and set(np.sign(d)) == {-1, 1}
    assert d.max() == 1.0 and d.min() < -0.99  # both branches reached, and turned between


def test_labels_against_truth(rows) -> None:
    ok = rows[rows["label_ok"]]
    assert len(ok) > 0.9 * len(rows)
    err = np.abs(ok["theta_total_deg"] - ok["true_theta_total_deg"])
    assert np.median(err) <= 0.3 and np.percentile(err, 95) <= 1.0
    assert rows.loc[~rows["label_ok"], "theta_total_deg"].isna().any()  # a missing marker


def test_features_follow_the_physics(rows, rec, session) -> None:
    # Sweep to 120 deg: the tendons travel 8-14 mm and the light falls (bend loss).
    top = rows["true_theta_total_deg"].idxmax()
    assert rows["true_theta_total_deg"][top] > 100
    assert 8.0 < rows["flexor_mm"][top] < 14.0 and 8.0 < rows["extensor_mm"][top] < 14.0
    assert rows["intensity_ratio"][top] < 0.95
    rest = rows[rows["phase"] == "rest[0]"]
    assert np.abs(rest["flexor_mm"]).max() < 0.05
    assert rest["intensity_ratio"].median() == pytest.approx(1.0, abs=0.005)
    # I0 is the rest-phase median, close to what capture recorded.
    assert session["align"]["i0_counts"] == pytest.approx(rec.i0_counts, rel=0.01)
    # Photodiode volts and the ratio are the rig.features functions of the same counts.
    counts = rows["intensity_ratio"] * session["align"]["i0_counts"]
    np.testing.assert_allclose(rows["photodiode_v"], features.photodiode_v_from_counts(counts))
    # Force: the press on the hard surface loads the tip; the load cell follows the truth.
    press = rows[rows["phase"] == "press[2]"]
    assert press["true_force_n"].max() > 1.0
    assert np.abs(rows["force_n"] - rows["true_force_n"]).max() < 0.1
    # Direction is the rig.features rule over the rows' flexor displacement.
    np.testing.assert_array_equal(
        rows["direction"], features.direction_from_flexor_mm(rows["flexor_mm"])
    )
    # Motor present loads ride along: the flexor works harder with the finger closed.
    closed = rows["true_theta_total_deg"] > 90
    assert np.isfinite(rows[["flexor_load", "extensor_load"]].to_numpy()).all()
    assert rows["flexor_load"][closed].mean() > rows["flexor_load"][rest.index].mean()
    # The tendon stretch is the load change since the rest phase (rig.features), zero there:
    # with the loads as read (align.load_tau_s=0), exactly the rule on the rows' loads ...
    markers = pd.read_parquet(Path(session["root"]) / "interim" / SESSION / "markers.parquet")
    as_read = align_recording(
        rec, markers, validate_config(compose(["align.load_tau_s=0"])), SESSION
    ).rows
    stretch = features.tendon_stretch_mm_from_loads(
        rows["flexor_load"], rows["extensor_load"], tuple(session["align"]["rest_loads"]),
        default_rig().finger.tendon_compliance_mm_per_n,
    )  # fmt: skip
    np.testing.assert_allclose(as_read["flexor_stretch_mm"], stretch[0], atol=1e-12)
    np.testing.assert_allclose(as_read["extensor_stretch_mm"], stretch[1], atol=1e-12)
    # ... and by default from the loads low-passed: the same level, less read noise at rest.
    assert abs(float(np.median(rows["flexor_stretch_mm"][rest.index]))) < 0.05
    assert rows["flexor_stretch_mm"][closed].mean() > 0.2
    held = rest.index[len(rest) // 2 :]
    assert rows["flexor_stretch_mm"][held].std() < 0.8 * as_read["flexor_stretch_mm"][held].std()


def test_report_files(session) -> None:
    root = Path(session["root"]) / "processed"
    report = json.loads((root / f"{SESSION}.report.json").read_text())
    assert report["rows"] == session["capture"]["frames"]
    assert {"camera", "board", "motors", "stage"} <= set(report["clocks"])
    assert report["clocks"]["board"]["residual_ms"]["p99"] < 3.0
    assert report["rig_config_from"] == "recording"
    md = (root / f"{SESSION}.report.md").read_text()
    assert "frame_exposure" in md and "clocks.png" in md
    assert (root / f"{SESSION}.clocks.png").stat().st_size > 10_000


def test_same_input_same_rows(session, rec) -> None:
    cfg = validate_config(session["cfg"])
    markers = pd.read_parquet(Path(session["root"]) / "interim" / SESSION / "markers.parquet")
    a = align_recording(rec, markers, cfg, SESSION).rows
    b = align_recording(rec, markers, cfg, SESSION).rows
    pd.testing.assert_frame_equal(a, b)


# --------------------------------------------------------------------------------------------
# Gaps, truncation, bad input


def _board_without(rec, lo_s: float, hi_s: float):
    """``rec`` with board samples received between ``lo_s`` and ``hi_s`` removed."""
    b = rec.board
    t = (b["host_time_ns"] - b["host_time_ns"].iloc[0]) * 1e-9
    tables = dict(rec.tables)
    tables["/board/samples"] = b[(t < lo_s) | (t > hi_s)].reset_index(drop=True)
    return type(rec)(**{**rec.__dict__, "tables": tables})


def test_gap_is_reported_not_interpolated(session, rec) -> None:
    cfg = validate_config(session["cfg"])
    markers = pd.read_parquet(Path(session["root"]) / "interim" / SESSION / "markers.parquet")
    holed = _board_without(rec, 6.0, 6.5)
    out = align_recording(holed, markers, cfg, SESSION)
    assert len(out.gaps) == 1 and out.gaps[0].stream == "board"
    assert 0.5 <= out.gaps[0].duration_s <= 0.52
    n_lost = out.dropped["gap:board"]
    assert 13 <= n_lost <= 17  # half a second of 30 fps frames
    assert len(out.rows) == session["capture"]["frames"] - n_lost


def test_truncated_recording_is_aligned_up_to_its_end(session, tmp_path: Path) -> None:
    root = Path(session["root"])
    (tmp_path / "raw").mkdir()
    (tmp_path / "interim" / "cut").mkdir(parents=True)
    data = (root / "raw" / f"{SESSION}.mcap").read_bytes()
    (tmp_path / "raw" / "cut.mcap").write_bytes(data[: int(len(data) * 0.6)])  # killed mid-file
    markers = (root / "interim" / SESSION / "markers.parquet").read_bytes()
    (tmp_path / "interim" / "cut" / "markers.parquet").write_bytes(markers)
    cfg = compose(overrides(tmp_path, "session=cut", "align.plot=false"))
    report = align.run(cfg)["sessions"]["cut"]
    rec = read_recording(tmp_path / "raw" / "cut.mcap")
    assert report["recovered_recording"] and rec.recovered
    assert report["truncated"].startswith("unfinished file") and not session["align"]["truncated"]
    assert "TRUNCATED recording" in align.format_report(report)
    assert 0 < report["rows"] < session["capture"]["frames"]
    assert report["truth_timing_error"]["frame_exposure"]["max_ms"] < 1.0
    out = read_processed(tmp_path / "processed" / "cut.parquet")
    # Frames past the end of the shortest stream are dropped as outside it, counted.
    assert len(out) + sum(report["dropped"].values()) == len(rec.frames)
    last = min(rec.board["host_time_ns"].max(), rec.motor_state["host_time_ns"].max())
    assert out["exposure_host_ns"].max() <= last
    # Train refuses it, naming the session and the report that says so; with the switch it
    # trains, warned, and the run records it.
    small = ["model.targets=[theta_total_deg]", "model.train_stride=4", "split=random"]
    base = [*overrides(tmp_path, "session=cut"), f"paths.outputs={tmp_path / 'o'}", *TINY, *small]
    with pytest.raises(ValueError, match=r"^cut: its recording is truncated \(unfinished file.*"
                       r"cut\.report\.json\).*validation\.allow_truncated=true"):  # fmt: skip
        train.run(compose(base))
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").iterdir())
    summary = train.run(compose([*base, "validation.allow_truncated=true"]))
    run_info = json.loads((Path(summary["out_dir"]) / "run.json").read_text())
    assert run_info["truncated_sessions"] == {"cut": report["truncated"]} == summary["truncated"]
    assert "TRUNCATED recording of cut" in train.format_summary(summary)


def _align_modified(session, rec, **changes) -> None:
    """align_recording on ``rec`` with tables replaced (no file written)."""
    cfg = validate_config(session["cfg"])
    markers = pd.read_parquet(Path(session["root"]) / "interim" / SESSION / "markers.parquet")
    tables = dict(rec.tables)
    counts = dict(rec.message_counts)
    for topic, table in changes.items():
        topic = "/" + topic.replace("__", "/")
        tables[topic] = table
        counts[topic] = len(table)
    bad = type(rec)(**{**rec.__dict__, "tables": tables, "message_counts": counts})
    align_recording(bad, markers, cfg, "bad")


def test_stage_is_optional_and_old_recordings_use_the_current_rig(session, rec) -> None:
    cfg = validate_config(compose([]))  # the default rig: the board wraps at 2**32 us
    markers = pd.read_parquet(Path(session["root"]) / "interim" / SESSION / "markers.parquet")
    tables = {**rec.tables, "/stage/state": rec.stage.iloc[:0]}
    counts = {**rec.message_counts, "/stage/state": 0}
    old_rig = {k: v for k, v in rec.session["config"]["rig"].items() if k != "camera"}
    meta = {**rec.session, "config": {**rec.session["config"], "rig": old_rig}}
    bare = type(rec)(
        **{**rec.__dict__, "tables": tables, "message_counts": counts, "session": meta}
    )
    out = align_recording(bare, markers, cfg, SESSION)
    assert out.rows["stage_mm"].isna().all() and len(out.rows) == session["capture"]["frames"]
    assert "stage" not in out.clocks and not out.info["stage"]
    # A recorded rig config that no longer validates: the current one is used, whose 2**32 board
    # wrap makes the recording's 60 s wrap look like a second reset; the instants stay right.
    assert out.info["rig_config_from"] == "config"
    assert len(out.clocks["board"].resets) == 2
    assert np.abs(out.rows["theta_total_deg"] - out.rows["true_theta_total_deg"]).median() < 0.3


def test_hardware_session_has_no_truth_columns(session, rec, tmp_path: Path) -> None:
    from pipeline.dataset import has_truth, write_processed

    cfg = validate_config(session["cfg"])
    markers = pd.read_parquet(Path(session["root"]) / "interim" / SESSION / "markers.parquet")
    tables = {**rec.tables, "/sim/truth": pd.DataFrame()}
    counts = {**rec.message_counts, "/sim/truth": 0}
    real = type(rec)(**{**rec.__dict__, "tables": tables, "message_counts": counts})
    rows = align_recording(real, markers, cfg, "hw").rows
    assert not has_truth(rows) and not any(c.startswith("true_") for c in rows.columns)
    assert len(read_processed(write_processed(rows, tmp_path / "hw.parquet"))) == len(rows)


def test_missing_topic_names_session_and_topic(session, rec) -> None:
    with pytest.raises(AlignError, match=r"^bad: topic /board/samples has no messages"):
        _align_modified(session, rec, board__samples=rec.board.iloc[:0])
    with pytest.raises(AlignError, match=r"^bad: topic /motors/state"):
        _align_modified(session, rec, motors__state=rec.motor_state.iloc[:0])


def test_too_few_frames(session, rec) -> None:
    with pytest.raises(AlignError, match=r"^bad: 5 camera frames, at least 10"):
        _align_modified(session, rec, camera__color__meta=rec.frames.iloc[:5])


@pytest.mark.parametrize("garbage", ["constant", "random"])
def test_unfittable_clock(session, rec, garbage: str) -> None:
    b = rec.board.copy()
    if garbage == "constant":
        b["device_time_us"] = 123456
    else:
        b["device_time_us"] = np.random.default_rng(0).integers(0, 2**32, len(b))
    with pytest.raises(AlignError, match=r"^bad: device_time_us of board: .*(not a clock|advance)"):
        _align_modified(session, rec, board__samples=b)


def test_existing_output_refused_then_replaced(session) -> None:
    cfg = compose(overrides(Path(session["root"]), f"session={SESSION}", "align.plot=false"))
    out = Path(session["root"]) / "processed" / f"{SESSION}.parquet"
    before = out.stat().st_mtime_ns
    with pytest.raises(FileExistsError, match="overwrite=true"):
        align.run(cfg)
    assert out.stat().st_mtime_ns == before
    assert not align.needs_run(validate_config(cfg), SESSION)


def test_discovery_processes_stale_sessions_and_skips_partial(session, tmp_path: Path) -> None:
    root = Path(session["root"])
    for sub in ("raw", "interim/" + SESSION):
        (tmp_path / sub).mkdir(parents=True)
    os.link(root / "raw" / f"{SESSION}.mcap", tmp_path / "raw" / f"{SESSION}.mcap")
    (tmp_path / "raw" / "unfinished.mcap.partial").write_bytes(b"")
    markers = root / "interim" / SESSION / "markers.parquet"
    (tmp_path / "interim" / SESSION / "markers.parquet").write_bytes(markers.read_bytes())
    cfg = compose(overrides(tmp_path, "align.plot=false"))  # no session=: discovery
    first = align.run(cfg)
    assert list(first["sessions"]) == [SESSION]
    assert any("unfinished.mcap.partial" in n for n in first["skipped"])
    again = align.run(cfg)
    assert again["sessions"] == {} and any("up to date" in n for n in again["skipped"])
    # Newer markers make the dataset stale again.
    later = (tmp_path / "processed" / f"{SESSION}.parquet").stat().st_mtime + 10
    os.utime(tmp_path / "interim" / SESSION / "markers.parquet", (later, later))
    assert list(align.run(cfg)["sessions"]) == [SESSION]


def test_capture_session_without_markers_is_refused(tmp_path: Path, session) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    os.link(Path(session["root"]) / "raw" / f"{SESSION}.mcap", raw / "x.mcap")
    with pytest.raises(AlignError, match=r"^x: no .*markers.parquet \(run `make extract` first\)"):
        align.run(compose(overrides(tmp_path, "session=x")))


def test_tendon_load_cell_as_the_tension_input(session, rec, rows) -> None:
    """``align.tension_source=load_cell``: the stretch from the tendon cell, not present load."""
    assert np.isfinite(rows["tendon_force_n"]).all()  # the twin's board has the tendon cell
    cfg = validate_config(
        compose([*overrides(Path(session["root"])), "align.tension_source=load_cell"])
    )
    markers = pd.read_parquet(Path(session["root"]) / "interim" / SESSION / "markers.parquet")
    cell = align_recording(rec, markers, cfg, SESSION).rows
    steps = rec.truth[rec.truth["source"] == "step"]
    t_ns = steps["t_ns"].to_numpy(np.float64)
    # The feature's stretch is the linear 0.35 mm/N on the tension change (the fibre's own
    # softening, E(F), is not in it): judge the two tension sources against that of the truth.
    compliance = cfg.rig.finger.tendon_compliance_mm_per_n
    truth = compliance * steps["flexor_tension_n"].to_numpy(np.float64)
    exposure = cell["exposure_host_ns"].to_numpy(np.float64)
    # The stretch since the rest phase, as align measures it.
    at_rest = np.interp(exposure[(cell["phase"] == "rest[0]").to_numpy()], t_ns, truth)
    true_stretch = np.interp(exposure, t_ns, truth) - float(np.median(at_rest))
    ok = cell["phase"] != "before_protocol"

    def rmse(stretch: pd.Series) -> float:
        return float(np.sqrt(np.mean((stretch[ok] - true_stretch[ok]) ** 2)))

    # The cell reads tension; present load carries the gear-friction band and current offset.
    assert rmse(cell["flexor_stretch_mm"]) < 0.5 * rmse(rows["flexor_stretch_mm"])
    rest = cell[cell["phase"] == "rest[0]"]
    assert abs(float(np.median(rest["flexor_stretch_mm"]))) < 0.05
    # The extensor keeps present load (no cell on it).
    np.testing.assert_allclose(cell["extensor_stretch_mm"], rows["extensor_stretch_mm"])


@pytest.mark.parametrize(
    ("column", "value", "message"),
    [
        ("theta_pip_deg", np.nan, "theta_pip_deg=nan on a label_ok row"),
        ("theta_total_deg", np.inf, "theta_total_deg=inf on a label_ok row"),
        ("theta_dip_deg", 1000.0, "theta_dip_deg=1000.0 on a label_ok row"),
        ("label_ok", "as text", "column 'label_ok': dtype str, expected bool"),
        ("theta_total_deg", "+30", "by 30 deg, more than rig.camera.label_sum_tolerance_deg"),
    ],
)
def test_impossible_camera_labels_are_refused(
    session, tmp_path: Path, column: str, value: object, message: str
) -> None:
    root = Path(session["root"])
    (tmp_path / "raw").mkdir()
    (tmp_path / "raw" / "bad.mcap").write_bytes((root / "raw" / f"{SESSION}.mcap").read_bytes())
    markers = pd.read_parquet(root / "interim" / SESSION / "markers.parquet")
    row = int(np.flatnonzero(markers["label_ok"].to_numpy())[5])
    if value == "as text":  # "False" is a non-empty string: every row would pass as label_ok
        markers["label_ok"] = markers["label_ok"].map(str)
    elif value == "+30":  # inside the summed range, but not DIP + PIP + MCP
        markers.loc[row, column] += 30.0
    else:
        markers.loc[row, column] = value
    (tmp_path / "interim" / "bad").mkdir(parents=True)
    markers.to_parquet(tmp_path / "interim" / "bad" / "markers.parquet")
    cfg = compose(overrides(tmp_path, "session=bad", "align.plot=false"))
    with pytest.raises(AlignError, match=re.escape(message)) as info:
        align.run(cfg)
    if value != "as text":
        assert f"row {row} (frame " in str(info.value)
    assert not (tmp_path / "processed" / "bad.parquet").exists()  # nothing written


def test_a_total_that_is_not_the_sum_is_accepted_with_its_switch(
    session, tmp_path: Path, caplog
) -> None:
    root = Path(session["root"])
    (tmp_path / "raw").mkdir()
    (tmp_path / "raw" / "bad.mcap").write_bytes((root / "raw" / f"{SESSION}.mcap").read_bytes())
    markers = pd.read_parquet(root / "interim" / SESSION / "markers.parquet")
    row = int(np.flatnonzero(markers["label_ok"].to_numpy())[5])
    markers.loc[row, "theta_total_deg"] += 30.0
    (tmp_path / "interim" / "bad").mkdir(parents=True)
    markers.to_parquet(tmp_path / "interim" / "bad" / "markers.parquet")
    allow = "validation.allow_label_sum_mismatch=true"
    cfg = compose(overrides(tmp_path, "session=bad", "align.plot=false", allow))
    with caplog.at_level("WARNING", logger="pipeline.align.rows"):
        align.run(cfg)
    assert any(
        f"row {row} (frame" in r.getMessage() and allow in r.getMessage() for r in caplog.records
    )
    assert (tmp_path / "processed" / "bad.parquet").is_file()


def test_markers_of_another_recording_are_named_not_called_frames_without_image(
    session, rec
) -> None:
    cfg = validate_config(session["cfg"])
    markers = pd.read_parquet(Path(session["root"]) / "interim" / SESSION / "markers.parquet")
    scrambled = markers.copy()
    scrambled["host_time_ns"] = np.random.default_rng(0).permutation(markers["host_time_ns"])
    with pytest.raises(AlignError, match=r"^tw: markers.parquet's host_time_ns disagrees with "
                       r"the recording's for \d+ of \d+ frames it has \(first: frame \d+, .*run "
                       r"`make extract` again"):  # fmt: skip
        align_recording(rec, scrambled, cfg, SESSION)
    # A frame the table lacks is still one without an image (what extract drops).
    out = align_recording(rec, markers.iloc[5:], cfg, SESSION)
    assert out.dropped.get("no_image") == 5
