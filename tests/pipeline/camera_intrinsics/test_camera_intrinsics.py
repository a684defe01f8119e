"""make camera-intrinsics on rendered views of a chessboard seen by a known pinhole camera,
through the same cv2.VideoCapture calls the UVC camera makes (an MJPG .avi), or a folder."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline import camera_intrinsics
from pipeline.config import compose, validate_config
from rig.config import ConfigError, UvcConfig, load_rig_config
from rig.hardware.uvc import UvcCamera, load_intrinsics

#: The camera the views are rendered through (px) and the board (9 x 6 inner corners, 25 mm).
K_TRUE = np.array([[910.0, 0.0, 652.0], [0.0, 905.0, 371.0], [0.0, 0.0, 1.0]])
COLS, ROWS, SQUARE_MM = 9, 6, 25.0
PX_PER_MM = 4
N_VIEWS = 10
N_CHARUCO = 12


def board_texture() -> np.ndarray:
    """The printed board: (COLS + 1) x (ROWS + 1) squares and one white square of margin."""
    sq = int(SQUARE_MM * PX_PER_MM)
    w, h = (COLS + 3) * sq, (ROWS + 3) * sq
    img = np.full((h, w), 255, np.uint8)
    for i in range(COLS + 1):
        for j in range(ROWS + 1):
            if (i + j) % 2 == 0:
                img[(j + 1) * sq : (j + 2) * sq, (i + 1) * sq : (i + 2) * sq] = 0
    return img


def render_views(seed: int = 0) -> list[np.ndarray]:
    """The board at seeded poses 450-650 mm away, tilted up to 35 deg, as 1280x720 BGR frames."""
    rng = np.random.default_rng(seed)
    texture = board_texture()
    sq = SQUARE_MM * PX_PER_MM
    # Texture pixel -> board mm, with the first inner corner at the board's origin.
    to_mm = np.array(
        [[1 / PX_PER_MM, 0, -2 * SQUARE_MM], [0, 1 / PX_PER_MM, -2 * SQUARE_MM], [0, 0, 1]]
    )
    assert sq == 100.0
    frames = []
    for _ in range(N_VIEWS):
        rvec = rng.uniform(-0.6, 0.6, 3) * np.array([1.0, 1.0, 0.3])
        r, _ = cv2.Rodrigues(rvec)
        centre_mm = np.array([(COLS - 1) * SQUARE_MM / 2, (ROWS - 1) * SQUARE_MM / 2, 0.0])
        t = np.array([rng.uniform(-80, 80), rng.uniform(-50, 50), rng.uniform(450, 650)])
        t = t - r @ centre_mm
        h = K_TRUE @ np.column_stack([r[:, 0], r[:, 1], t]) @ to_mm
        gray = cv2.warpPerspective(texture, h, (1280, 720), flags=cv2.INTER_AREA, borderValue=128)
        frames.append(cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR))
    return frames


@pytest.fixture(scope="module")
def views_video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("calib") / "views.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (1280, 720))
    for frame in render_views():
        writer.write(frame)
    writer.release()
    return path


def _cfg(tmp_path: Path, source: Path | str, *extra: str):
    return compose(
        [
            "rig=hardware",
            "rig.hardware.camera=uvc",
            f"rig.hardware.uvc.intrinsics_path={tmp_path / 'camera' / 'intrinsics.json'}",
            f"camera_intrinsics.source={source}",
            *extra,
        ]
    )


def test_intrinsics_from_views_through_the_camera_match_the_renderer(
    views_video: Path, tmp_path: Path
) -> None:
    cfg = _cfg(tmp_path, views_video)
    assert camera_intrinsics.needs_run(cfg)
    summary = camera_intrinsics.run(cfg)
    assert summary["views"] == N_VIEWS and summary["frames_read"] == N_VIEWS
    assert summary["fx_px"] == pytest.approx(K_TRUE[0, 0], rel=0.01)
    assert summary["fy_px"] == pytest.approx(K_TRUE[1, 1], rel=0.01)
    assert summary["cx_px"] == pytest.approx(K_TRUE[0, 2], abs=5.0)
    assert summary["cy_px"] == pytest.approx(K_TRUE[1, 2], abs=5.0)
    assert summary["rms_px"] < 0.5
    assert "reprojection RMS" in camera_intrinsics.format_summary(summary)
    assert not camera_intrinsics.needs_run(cfg)
    # Written where capture's UVC camera finds it, which then reports it.
    path = Path(summary["path"])
    calib = load_intrinsics(path, 1280, 720)
    assert calib.K[0] == pytest.approx(summary["fx_px"]) and len(calib.D) == 5
    camera_cfg = dataclasses.replace(load_rig_config("hardware").camera, controls=None)
    uvc = UvcConfig(device=str(views_video), intrinsics_path=str(path))
    camera = UvcCamera(camera_cfg, uvc, backend="ffmpeg")
    camera.start()
    try:
        assert camera.calibration() == calib
    finally:
        camera.stop()
    with pytest.raises(FileExistsError, match="intrinsics exist; pass overwrite=true"):
        camera_intrinsics.run(cfg)
    assert json.loads(path.read_text())["views"] == N_VIEWS
    assert not list(path.parent.glob("*.tmp-*"))


def test_a_folder_of_frames_gives_the_same_fit(tmp_path: Path) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, frame in enumerate(render_views()):
        cv2.imwrite(str(folder / f"view_{i:02d}.jpg"), frame, [cv2.IMWRITE_JPEG_QUALITY, 95])
    summary = camera_intrinsics.run(_cfg(tmp_path, folder))
    assert summary["views"] == N_VIEWS
    assert summary["fx_px"] == pytest.approx(K_TRUE[0, 0], rel=0.01)


def test_a_pattern_not_found_or_a_bad_source_is_one_line(tmp_path: Path) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, frame in enumerate(render_views()[:3]):
        cv2.imwrite(str(folder / f"view_{i:02d}.jpg"), frame)
    cfg = _cfg(tmp_path, folder, "camera_intrinsics.pattern_size=[8,5]")
    with pytest.raises(ValueError, match=r"the chessboard \[8, 5\] was found in 0 of 3 frames"):
        camera_intrinsics.run(cfg)
    (folder / "view_00.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(ValueError, match=r"view_00\.jpg: not a JPEG image"):
        camera_intrinsics.run(_cfg(tmp_path, folder))
    with pytest.raises(ValueError, match="is neither 'camera' nor a folder or video file"):
        camera_intrinsics.run(_cfg(tmp_path, tmp_path / "nothing"))
    with pytest.raises(ValueError, match="needs rig=hardware"):
        camera_intrinsics.run(compose([]))
    assert not (tmp_path / "camera" / "intrinsics.json").exists()


def test_a_charuco_board_gives_the_renderers_camera(tmp_path: Path) -> None:
    cols, rows, square_mm, marker_mm, px_per_mm, margin_px = 7, 5, 30.0, 22.0, 4, 60
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    board = cv2.aruco.CharucoBoard((cols, rows), square_mm, marker_mm, dictionary)
    size = (
        int(cols * square_mm * px_per_mm) + 2 * margin_px,
        int(rows * square_mm * px_per_mm) + 2 * margin_px,
    )
    texture = board.generateImage(size, marginSize=margin_px)
    to_mm = np.array(
        [
            [1 / px_per_mm, 0, -margin_px / px_per_mm],
            [0, 1 / px_per_mm, -margin_px / px_per_mm],
            [0, 0, 1],
        ]
    )
    rng = np.random.default_rng(3)
    folder = tmp_path / "charuco"
    folder.mkdir()
    for i in range(N_CHARUCO):
        r, _ = cv2.Rodrigues(rng.uniform(-0.5, 0.5, 3) * np.array([1.0, 1.0, 0.3]))
        centre = np.array([cols * square_mm / 2, rows * square_mm / 2, 0.0])
        t = (
            np.array([rng.uniform(-60, 60), rng.uniform(-40, 40), rng.uniform(450, 600)])
            - r @ centre
        )
        h = K_TRUE @ np.column_stack([r[:, 0], r[:, 1], t]) @ to_mm
        gray = cv2.warpPerspective(texture, h, (1280, 720), flags=cv2.INTER_AREA, borderValue=128)
        cv2.imwrite(str(folder / f"view_{i}.jpg"), gray, [cv2.IMWRITE_JPEG_QUALITY, 95])
    extra = [
        "camera_intrinsics.pattern=charuco",
        f"camera_intrinsics.pattern_size=[{cols},{rows}]",
        f"camera_intrinsics.square_mm={square_mm}",
        f"camera_intrinsics.marker_mm={marker_mm}",
        f"camera_intrinsics.views={N_CHARUCO}",
    ]
    summary = camera_intrinsics.run(_cfg(tmp_path, folder, *extra))
    assert summary["views"] == N_CHARUCO and summary["pattern"] == "charuco", summary
    assert summary["fx_px"] == pytest.approx(K_TRUE[0, 0], rel=0.01)
    assert summary["fy_px"] == pytest.approx(K_TRUE[1, 1], rel=0.01)
    # ChArUco corners come out a little biased across the markers here (about 7 px of cx on
    # these renders), so the principal point is held to 10 px.
    assert summary["cx_px"] == pytest.approx(K_TRUE[0, 2], abs=10.0)
    assert summary["cy_px"] == pytest.approx(K_TRUE[1, 2], abs=10.0)
    with pytest.raises(ValueError, match=r"camera_intrinsics\.marker_mm: 40\.0 must be smaller"):
        camera_intrinsics.run(
            _cfg(tmp_path, folder, *extra[:3], "camera_intrinsics.marker_mm=40", "overwrite=true")
        )


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("camera_intrinsics.pattern=chessbord", "camera_intrinsics.pattern: must be one of"),
        ("camera_intrinsics.views=1", "camera_intrinsics.views: must be >= 3"),
        ("camera_intrinsics.square_mm=-1", "camera_intrinsics.square_mm: must be > 0"),
    ],
)
def test_its_settings_are_checked_before_any_frame_is_read(override: str, message: str) -> None:
    # Checked at the door: past it, a misspelt pattern would reach the ChArUco detector.
    with pytest.raises(ConfigError, match=re.escape(message)):
        validate_config(compose([override]))
