"""``extract.mkv=<file>``: a k4arecorder recording labelled alone, the same way as a session's
frames; and ``markers-tune`` on a frame taken straight from a recording."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from pipeline import extract
from pipeline.config import compose
from pipeline.extract import grab, tune
from pipeline.extract.frames import frame_from_file
from pipeline.files import markers_path
from pipeline.recording import read_recording
from rig.interfaces import DeviceError
from tests.helpers.cli import run_command
from tests.helpers.k4a_recording import REAL_RECORDING, write_k4a_mkv

N_FRAMES = 24
LABELS = ["frame", "label_ok", "flags", "status", "theta_dip_deg", "theta_pip_deg"]
LABELS += ["theta_mcp_deg", "theta_total_deg", "tip_x_px", "tip_y_px", "base_x_px"]


@pytest.fixture(scope="module")
def twin_jpegs(shared_twin_session) -> tuple[list[bytes], pd.DataFrame]:
    """The first frames of the shared twin session and their rows of its markers table."""
    rec = read_recording(shared_twin_session["capture"]["path"])
    frames = [f.jpeg for f, _ in zip(rec.iter_frames(), range(N_FRAMES), strict=False)]
    cfg = shared_twin_session["cfg"]
    markers = pd.read_parquet(markers_path(cfg, cfg.session))
    return frames, markers.iloc[:N_FRAMES].reset_index(drop=True)


def _extract(tmp_path: Path, mkv: Path, *extra: str) -> tuple[dict, pd.DataFrame]:
    cfg = compose([
        f"paths.interim={tmp_path / 'interim'}", f"extract.mkv={mkv}", "extract.progress=false",
        "extract.n_jobs=1", *extra,
    ])  # fmt: skip
    (summary,) = extract.run(cfg)["sessions"].values()
    return summary, pd.read_parquet(summary["output"])


def test_an_mkv_alone_is_labelled_as_its_frames_are_in_a_session(
    twin_jpegs, tmp_path: Path
) -> None:
    frames, session_rows = twin_jpegs
    mkv = write_k4a_mkv(tmp_path / "first-look.mkv", frames, start_offset_ns=1_000_000)
    summary, got = _extract(tmp_path, mkv)
    assert summary["session"] == "first-look" and summary["frames"] == N_FRAMES
    assert summary["output"] == str(tmp_path / "interim" / "first-look" / "markers.parquet")
    assert summary["label_ok"] > N_FRAMES // 2  # the twin's markers are found
    # The same frames give the same labels, bit for bit, as in the session they came from.
    pd.testing.assert_frame_equal(got[LABELS], session_rows[LABELS])
    # Times are the recording's own: its device clock, and host time on the same timeline.
    assert list(got["device_time_us"]) == [1000 + 33_333 * i for i in range(N_FRAMES)]
    assert list(got["host_time_ns"]) == list(got["device_time_us"] * 1000)
    assert summary["camera"]["serial"] == "000123456789" and summary["truncated"] is None
    with pytest.raises(FileExistsError, match="overwrite=true"):
        _extract(tmp_path, mkv)
    _extract(tmp_path, mkv, "overwrite=true", "session=bench-look")
    assert (tmp_path / "interim" / "bench-look" / "markers.parquet").is_file()


def test_a_bgra_mkv_is_labelled_from_its_pixels(twin_jpegs, tmp_path: Path) -> None:
    frames, session_rows = twin_jpegs
    frames, session_rows = frames[:10], session_rows.iloc[:10]
    pixels = [cv2.imdecode(np.frombuffer(f, np.uint8), cv2.IMREAD_COLOR) for f in frames]
    bgra = [cv2.cvtColor(p, cv2.COLOR_BGR2BGRA).tobytes() for p in pixels]
    mkv = write_k4a_mkv(tmp_path / "bgra.mkv", bgra, fourcc="BGRA")
    summary, got = _extract(tmp_path, mkv)
    assert summary["camera"]["color_mode"] == "BGRA_720P"
    # The pixels of the decoded JPEGs, decoded at the detector's scale another way: the same
    # frames labelled, the angles within a tenth of a degree.
    assert list(got["label_ok"]) == list(session_rows["label_ok"])
    ok = got["label_ok"].to_numpy()
    diff = got.loc[ok, "theta_total_deg"].to_numpy() - session_rows.loc[ok, "theta_total_deg"]
    assert ok.sum() > 5 and np.abs(diff).max() < 0.1


def test_a_real_kinect_recording_labels_nothing_false(tmp_path: Path) -> None:
    summary, got = _extract(tmp_path, REAL_RECORDING, "extract.min_frames=1")
    assert summary["frames"] == 1 and summary["label_ok"] == 0  # a mug and a window
    assert got["status"].tolist() == ["missing"]
    assert summary["camera"]["serial"] == "001514394512"
    assert "camera: MJPG_720P, serial 001514394512" in extract.format_report(summary)


def test_an_mkv_that_is_not_a_recording_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "holiday.mkv"
    bad.write_bytes(b"\x1a\x45\xdf\xa3" + bytes(60))
    with pytest.raises(DeviceError, match=rf"^Kinect recording {bad}: [^\n]*$"):
        _extract(tmp_path, bad)
    assert not (tmp_path / "interim" / "holiday").exists()


def test_too_few_frames_names_the_key(tmp_path: Path) -> None:
    with pytest.raises(extract.ExtractError, match=r"1 frames .*extract\.min_frames"):
        _extract(tmp_path, REAL_RECORDING)


def test_markers_tune_takes_a_frame_from_a_recording(twin_jpegs, tmp_path: Path) -> None:
    frames, session_rows = twin_jpegs
    mkv = write_k4a_mkv(tmp_path / "look.mkv", frames)
    data, where = frame_from_file(mkv, 5)
    assert data == frames[5] and where == f"{mkv} frame 5"
    out = tmp_path / "tune.png"
    result = tune.tune(compose([]), mkv, out, frame=5)
    assert result.angles_deg[3] == pytest.approx(session_rows["theta_total_deg"].iloc[5])
    sheet = cv2.imread(str(out))
    assert sheet is not None and sheet.shape[1] == 1280
    with pytest.raises(ValueError, match=rf"{mkv}: frame=99, but the recording has 24 colour"):
        frame_from_file(mkv, 99)


def test_markers_tune_takes_a_frame_from_a_session(
    shared_twin_session, twin_jpegs, tmp_path: Path
) -> None:
    frames, _ = twin_jpegs
    mcap = Path(shared_twin_session["capture"]["path"])
    data, where = frame_from_file(mcap, 7)
    assert data == frames[7] and where == f"{mcap} frame 7"
    with pytest.raises(ValueError, match=r"frame=3: .*frame\.jpg is an image, not a recording"):
        frame_from_file(_jpeg_file(tmp_path, frames[0]), 3)


def _jpeg_file(folder: Path, data: bytes) -> Path:
    path = folder / "frame.jpg"
    path.write_bytes(data)
    return path


def test_markers_grab_writes_the_recorded_jpeg_for_markers_tune(twin_jpegs, tmp_path) -> None:
    frames, session_rows = twin_jpegs
    mkv = write_k4a_mkv(tmp_path / "bench.mkv", frames[:4])
    camera = ["rig=hardware", "rig.hardware.camera=mkv", f"rig.hardware.mkv_path={mkv}"]
    out = tmp_path / "grab" / "frame.jpg"
    frame = grab.grab(compose(camera), out, skip=2)
    assert frame.index == 2 and out.read_bytes() == frames[2]  # the camera's JPEG, unchanged
    png_args = [f"markers_grab.out_path={tmp_path / 'f.png'}", "markers_grab.skip=1"]
    assert run_command(grab, [*camera, *png_args]) == 0
    png = cv2.imread(str(tmp_path / "f.png"))
    assert png.shape == (720, 1280, 3)
    result = tune.tune(compose([]), out, tmp_path / "sheet.png")
    assert result.angles_deg[3] == pytest.approx(session_rows["theta_total_deg"].iloc[2], abs=0.2)
    with pytest.raises(DeviceError, match=rf"{mkv}: ended after 4 frames: the replayed camera"):
        grab.grab(compose(camera), out, skip=9)


def test_markers_grab_from_the_twin_and_its_errors(tmp_path: Path, capsys) -> None:
    out = tmp_path / "twin.jpg"
    assert run_command(grab, [f"markers_grab.out_path={out}", "markers_grab.skip=1"]) == 0
    said = capsys.readouterr().out
    assert f'next: make markers-tune ARGS="markers_tune.image={out}"' in said
    assert tune.tune(compose([]), out, tmp_path / "sheet.png").label_ok  # the finger at rest
    assert run_command(grab, ["rig=nope"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "rig/nope" in err
    assert run_command(grab, ["rig=hardware", "rig.hardware.camera=mkv"]) == 1
    assert "rig.hardware.mkv_path" in capsys.readouterr().err
    assert run_command(grab, ["markers_grab.skip=-1"]) == 1
    assert "markers_grab.skip: must be >= 0" in capsys.readouterr().err
    missing = tmp_path / "nope.mkv"
    mkv_args = ["rig=hardware", "rig.hardware.camera=mkv", f"rig.hardware.mkv_path={missing}"]
    assert run_command(grab, mkv_args) == 1
    assert capsys.readouterr().err == f"error: Kinect recording {missing}: no such file\n"
