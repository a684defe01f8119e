"""Real photographs without markers raise no label (and how many candidates each raised), and
detection on the twin's frames gives the labels it gave when the photographs came in, to the
bit (``tests/assets/twin_frames/labels.json``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from pipeline.config import compose
from pipeline.extract import photos
from pipeline.extract.markers import MarkerTracker, detect_in_jpeg, results_to_frame
from pipeline.extract.photos import PHOTOS, candidate_rows, format_table, photo_frames
from tests.helpers.cli import run_command

TWIN_FRAMES = Path(__file__).resolve().parents[2] / "assets" / "twin_frames"


def _exact(value: object) -> object:
    """A cell as text that keeps every bit (floats as hex; NaN as "nan")."""
    if isinstance(value, float | np.floating):
        return "nan" if math.isnan(value) else float(value).hex()
    return value.item() if isinstance(value, np.generic) else value


def twin_labels() -> dict[str, list[dict[str, object]]]:
    """The markers table of the stored twin frames, searched whole and tracked in order."""
    cfg = compose([]).markers
    jpegs = [p.read_bytes() for p in sorted(TWIN_FRAMES.glob("frame_*.jpg"))]
    tracker = MarkerTracker(cfg)
    out = {}
    for name, results in (
        ("whole", [detect_in_jpeg(j, cfg) for j in jpegs]),
        ("tracked", [detect_in_jpeg(j, cfg, tracker) for j in jpegs]),
    ):
        table = results_to_frame(results)
        out[name] = [{k: _exact(v) for k, v in row.items()} for row in table.to_dict("records")]
    return out


def test_detection_on_twin_frames_is_unchanged_to_the_bit() -> None:
    expected = json.loads((TWIN_FRAMES / "labels.json").read_text())
    got = twin_labels()
    assert got == expected
    assert sum(r["label_ok"] for r in got["whole"]) == 3  # one frame misses a marker


@pytest.fixture(scope="module")
def kinect_frame() -> bytes:
    """The one colour frame of the real Azure Kinect recording in tests/assets."""
    from rig.hardware.kinect import KinectPlayback
    from tests.helpers.k4a_recording import REAL_RECORDING

    camera = KinectPlayback(REAL_RECORDING, backend="pyav")
    camera.start()
    try:
        frame = camera.read()
    finally:
        camera.stop()
    assert frame is not None
    return frame.data


def test_real_photographs_raise_no_label(kinect_frame: bytes) -> None:
    cfg = compose([])
    cam = cfg.rig.camera
    frames = photo_frames(cam.width, cam.height, cam.jpeg_quality)
    frames["kinect"] = kinect_frame
    rows = candidate_rows(frames, cfg.markers)
    assert [r["frame"] for r in rows] == [*PHOTOS, "kinect"]
    assert not any(r["label_ok"] for r in rows)
    # Not for want of looking: the photographs do raise candidates, refused as a whole.
    assert sum(sum(r["candidates"].values()) for r in rows) > 0
    table = format_table(rows)
    assert table.splitlines()[0].startswith("| frame | base candidates (n) |")
    assert len(table.splitlines()) == 2 + len(rows)


def test_the_command_prints_the_table_and_refuses_a_non_jpeg(
    tmp_path: Path, kinect_frame: bytes, capsys: pytest.CaptureFixture[str]
) -> None:
    frame = tmp_path / "rig.jpg"
    frame.write_bytes(kinect_frame)
    assert run_command(photos, [f"markers_photos.images=[{frame}]"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1].startswith("| rig.jpg |") and lines[-1].endswith("| no |")
    (tmp_path / "x.jpg").write_text("hello")
    assert run_command(photos, [f"markers_photos.images=[{tmp_path / 'x.jpg'}]"]) == 1
    assert capsys.readouterr().err == f"error: {tmp_path / 'x.jpg'}: not a JPEG frame\n"
