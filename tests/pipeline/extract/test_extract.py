"""The extract stage on a real twin capture: markers.parquet, label accuracy, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline import extract
from pipeline.config import compose
from pipeline.extract import ExtractError
from pipeline.recording import RecordingWriter, read_recording
from rig.config import MARKERS
from rig.interfaces import BoardSample, ColorFrame
from tests.helpers.twin_session import SESSION, overrides

pytestmark = pytest.mark.slow  # shares one real twin capture (~10 s) with test_align


@pytest.fixture(scope="module")
def session(shared_twin_session) -> dict:
    return shared_twin_session


@pytest.fixture(scope="module")
def markers(session) -> pd.DataFrame:
    return pd.read_parquet(Path(session["root"]) / "interim" / SESSION / "markers.parquet")


@pytest.fixture(scope="module")
def rec(session):
    return read_recording(Path(session["root"]) / "raw" / f"{SESSION}.mcap")


def test_one_row_per_frame_with_times_and_flags(markers, rec) -> None:
    assert len(markers) == len(rec.frames)
    np.testing.assert_array_equal(markers["frame"], rec.frames["index"])
    np.testing.assert_array_equal(markers["host_time_ns"], rec.frames["host_time_ns"])
    np.testing.assert_array_equal(markers["device_time_us"], rec.frames["device_time_us"])
    for m in MARKERS:
        missing = markers[f"{m}_status"] == "missing"
        assert markers.loc[missing, f"{m}_x_px"].isna().all()
        assert markers.loc[~missing, [f"{m}_x_px", f"{m}_y_px"]].notna().all().all()
    assert set(markers["status"]) <= {"ok", "missing", "ambiguous", "implausible"}
    assert (markers["status"] == "ok").eq(markers["label_ok"]).all()
    assert (markers["flags"] == "").eq(markers["label_ok"]).all()


def test_label_accuracy_against_truth(markers, rec, session) -> None:
    frames = rec.truth[rec.truth["source"] == "frame"].set_index("frame_index")
    ok = markers[markers["label_ok"]]
    true_total = frames.loc[ok["frame"], "theta_total_deg"].to_numpy()
    err = np.abs(ok["theta_total_deg"].to_numpy() - true_total)
    assert len(ok) > 0.9 * len(markers)
    assert np.median(err) <= 0.3 and np.percentile(err, 95) <= 1.0
    # No frame is flagged good while the truth says a marker was hidden or out of frame.
    visible = frames.loc[ok["frame"], "markers_visible"]
    assert all(all(v.values()) for v in visible)
    # The twin did hide some markers, and those frames were flagged.
    hidden = [i for i, v in frames["markers_visible"].items() if not all(v.values())]
    assert hidden and not markers.set_index("frame").loc[hidden, "label_ok"].any()
    summary = session["extract"]["truth"]
    assert summary["total_abs_err_deg"]["median"] == pytest.approx(np.median(err))
    assert summary["label_ok_with_hidden_marker"] == 0


def test_summary_file(session) -> None:
    path = Path(session["root"]) / "interim" / SESSION / "extract.json"
    summary = json.loads(path.read_text())
    assert summary["frames"] == session["capture"]["frames"]
    assert summary["n_jobs"] == 2 and summary["frames_per_s"] > 0
    # Per core: over the cores the two workers can occupy (one on a one-core machine).
    assert summary["cores"] == extract.cores_used(2) and 1 <= summary["cores"] <= 2
    assert summary["frames_per_s_per_core"] == pytest.approx(
        summary["frames_per_s"] / summary["cores"], abs=0.1
    )
    assert f"{summary['frames_per_s_per_core']} frames/s per core" in extract.format_report(summary)


def test_existing_output_refused(session) -> None:
    cfg = compose(overrides(Path(session["root"]), f"session={SESSION}"))
    with pytest.raises(FileExistsError, match="overwrite=true"):
        extract.run(cfg)
    assert not extract.needs_run(extract.validate_config(cfg), SESSION)


def test_truncated_recording_is_extracted_up_to_its_end(session, tmp_path: Path) -> None:
    data = (Path(session["root"]) / "raw" / f"{SESSION}.mcap").read_bytes()
    (tmp_path / "raw").mkdir()
    (tmp_path / "raw" / "cut.mcap").write_bytes(data[: len(data) // 4])
    (tmp_path / "raw" / "other.mcap.partial").write_bytes(data[:1000])
    out = extract.run(compose(overrides(tmp_path)))  # discovery: cut.mcap, not the .partial
    assert list(out["sessions"]) == ["cut"]
    assert any("other.mcap.partial" in note for note in out["skipped"])
    s = out["sessions"]["cut"]
    assert s["recovered_recording"] and 10 < s["frames"] < session["capture"]["frames"] / 2
    assert s["truncated"].startswith("unfinished file")  # called what it is
    assert "TRUNCATED recording: unfinished file" in extract.format_report(s)
    assert session["extract"]["truncated"] is None  # the whole capture is not
    table = pd.read_parquet(tmp_path / "interim" / "cut" / "markers.parquet")
    assert len(table) == s["frames"] and table["label_ok"].mean() > 0.9


def test_a_corrupt_chunk_is_reported_not_passed_over(session, tmp_path: Path) -> None:
    data = bytearray((Path(session["root"]) / "raw" / f"{SESSION}.mcap").read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside a chunk: its CRC or its lz4 stream fails
    (tmp_path / "raw").mkdir()
    (tmp_path / "raw" / "bad.mcap").write_bytes(bytes(data))
    s = extract.run(compose(overrides(tmp_path)))["sessions"]["bad"]
    assert any("skipped a corrupt chunk" in w for w in s["recording_warnings"])
    assert "recording: " in extract.format_report(s) and s["frames"] < session["capture"]["frames"]
    assert session["extract"]["recording_warnings"] == []


def _write(path: Path, frames: list, board: bool = True) -> None:
    with RecordingWriter(path, session=path.stem) as w:
        if board:
            w.write_board([BoardSample(i, 1000 * i, 10**9 + 5_000_000 * i, 700, 0.0, 0.0)
                           for i in range(50)])  # fmt: skip
        for f in frames:
            w.write_frame(f)


def test_bad_recordings_name_the_session(session, rec, tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    jpegs = []
    for f in rec.iter_frames():
        jpegs.append(ColorFrame(f.index, f.device_time_us, f.host_time_ns, "jpeg", f.jpeg,
                                1280, 720))  # fmt: skip
        if len(jpegs) == 5:
            break
    _write(raw / "noframes.mcap", [])
    _write(raw / "five.mcap", jpegs)
    (raw / "junk.mcap").write_bytes(b"not an mcap file at all")
    cases = {
        "noframes": r"^noframes: no camera frames \(topic /camera/color/meta is empty\)",
        "five": r"^five: 5 camera frames, at least 10 are needed",
        "junk": r"^junk: .*junk.mcap",
    }
    for name, message in cases.items():
        with pytest.raises(ExtractError, match=message):
            extract.run(compose(overrides(tmp_path, f"session={name}")))
        assert not (tmp_path / "interim" / name / "markers.parquet").exists()
    with pytest.raises(FileNotFoundError, match=r"^nothing: no recording"):
        extract.run(compose(overrides(tmp_path, "session=nothing")))


def test_thresholds_that_label_no_frame_are_said_by_extract_and_align(
    session, tmp_path: Path, caplog
) -> None:
    from pipeline import align

    root = Path(session["root"])
    (tmp_path / "raw").mkdir()
    (tmp_path / "raw" / f"{SESSION}.mcap").hardlink_to(root / "raw" / f"{SESSION}.mcap")
    # No blob can be this large: every marker missing in every frame.
    args = overrides(tmp_path, f"session={SESSION}", "markers.min_area_px=4999", "align.plot=false")
    with caplog.at_level("WARNING"):
        s = extract.run(compose(args))["sessions"][SESSION]
        report = align.run(compose(args))["sessions"][SESSION]
    assert s["label_ok"] == 0 and s["frames"] == session["capture"]["frames"]
    for said in (s["no_label"], report["no_label"], extract.format_report(s)):
        assert "make markers-tune" in said and f"{SESSION}: no " in said
    assert "NO LABEL" in align.format_report(report) and report["label_ok_rows"] == 0
    assert sum("make markers-tune" in r.getMessage() for r in caplog.records) == 2
    written = json.loads((tmp_path / "interim" / SESSION / "extract.json").read_text())
    assert written["no_label"] == s["no_label"]  # and kept beside the table
    assert "no_label" not in session["extract"]  # a session with labels says nothing of it
