"""k4arecorder ``.mkv`` files read with PyAV: a real recording, the SDK's own reference numbers,
and k4arecorder-layout files written here for the edge cases (tests/helpers/k4a_recording.py)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from rig.hardware.k4a_mkv import color_calibration
from rig.hardware.kinect import KinectPlayback
from rig.interfaces import Camera, DeviceError
from rig.twin.clocks import TwinClock
from tests.helpers.k4a_recording import (
    REAL_RECORDING,
    SDK_CALIBRATION,
    jpeg_frames,
    real_calibration_json,
    write_k4a_mkv,
)

#: pyk4a's tests/functional/test_playback.py, run on the real SDK: the recording's one colour
#: image and its start offset.
SDK_COLOR_TIMESTAMP_US = 800_222
SDK_START_OFFSET_US = 336_277


def _read_all(camera: KinectPlayback) -> list:
    frames = []
    while (frame := camera.read()) is not None:
        frames.append(frame)
    return frames


def test_the_real_recording_gives_its_jpeg_the_sdks_timestamp_and_tags() -> None:
    camera = KinectPlayback(REAL_RECORDING, backend="pyav")
    assert isinstance(camera, Camera)
    camera.start()
    try:
        assert camera.backend == "pyav"
        (frame,) = _read_all(camera)
        assert camera.read() is None  # stays at the end
        assert frame.device_time_us == SDK_COLOR_TIMESTAMP_US
        assert frame.host_time_ns == SDK_COLOR_TIMESTAMP_US * 1000  # the recording's timeline
        assert (frame.index, frame.encoding, frame.width, frame.height) == (0, "jpeg", 1280, 720)
        # The recorded bytes themselves: found whole in the file, a JPEG from SOI to EOI.
        assert frame.data[:2] == b"\xff\xd8" and frame.data[-2:] == b"\xff\xd9"
        assert REAL_RECORDING.read_bytes().find(frame.data) > 0
        image = cv2.imdecode(np.frombuffer(frame.data, np.uint8), cv2.IMREAD_COLOR)
        assert image.shape == (720, 1280, 3)
        meta = camera.session_meta()
        assert meta["color_mode"] == "MJPG_720P" and meta["fps"] == 5.0
        assert meta["serial"] == "001514394512"
        assert (meta["color_firmware"], meta["depth_firmware"]) == ("1.6.110", "1.6.79")
        assert meta["start_offset_ns"] // 1000 == SDK_START_OFFSET_US
        assert meta["intrinsics"] is True
        # Depth, IR and IMU are there and skipped: only their tags are kept.
        assert meta["tags"]["K4A_DEPTH_MODE"] == "NFOV_UNBINNED"
    finally:
        camera.stop()
    with pytest.raises(DeviceError, match="read while stopped"):
        camera.read()


def test_without_pyk4a_the_recording_is_read_through_pyav(monkeypatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "pyk4a", None)  # import pyk4a -> ImportError
    camera = KinectPlayback(REAL_RECORDING)
    camera.start()
    try:
        assert camera.backend == "pyav"
        assert camera.read().device_time_us == SDK_COLOR_TIMESTAMP_US
    finally:
        camera.stop()


def test_the_real_recordings_intrinsics_follow_the_sdks_720p_conversion() -> None:
    camera = KinectPlayback(REAL_RECORDING, backend="pyav")
    camera.start()
    try:
        calib = camera.calibration()
    finally:
        camera.stop()
    params = _colour_params(json.loads(real_calibration_json()))
    k = calib.matrix
    assert (calib.width, calib.height, calib.distortion_model) == (
        1280,
        720,
        "rational_polynomial",
    )
    # 720P: the unitized 4:3 model on 1280x960, 120 rows cropped from the top, pixel centres.
    assert k[0, 2] == pytest.approx(params[0] * 1280 - 0.5, abs=1e-3)
    assert k[1, 2] == pytest.approx(params[1] * 960 - 120 - 0.5, abs=1e-3)
    assert k[0, 0] == pytest.approx(params[2] * 1280, abs=1e-3)
    assert k[1, 1] == pytest.approx(params[3] * 960, abs=1e-3)
    assert k[0, 0] == pytest.approx(k[1, 1], rel=1e-3)  # square pixels
    # OpenCV's order k1 k2 p1 p2 k3 k4 k5 k6 from the SDK's cx cy fx fy k1-k6 codx cody p2 p1.
    expected_d = [params[i] for i in (4, 5, 13, 12, 6, 7, 8, 9)]
    assert list(calib.D) == pytest.approx(expected_d, rel=1e-6)


def _colour_params(doc: dict) -> list[float]:
    (colour,) = [
        c
        for c in doc["CalibrationInformation"]["Cameras"]
        if c["Location"] == "CALIBRATION_CameraLocationPV0"
    ]
    return colour["Intrinsics"]["ModelParameters"]


def test_intrinsics_project_as_the_sdk_does() -> None:
    # The SDK's transformation_3d_to_2d test: its legacy 16:9 calibration in the 2160P mode.
    calib = color_calibration(SDK_CALIBRATION.read_bytes(), 3840, 2160)
    point_mm = np.array([[-37.6291695, 63.3947754, 1001.46521]])
    px, _ = cv2.projectPoints(point_mm, np.zeros(3), np.zeros(3), calib.matrix, np.array(calib.D))
    assert px.reshape(2) == pytest.approx([1835.689453, 1206.290039], abs=1e-3)
    swapped = np.array(calib.D)[[0, 1, 3, 2, 4, 5, 6, 7]]  # p1 and p2 in the SDK's order
    wrong, _ = cv2.projectPoints(point_mm, np.zeros(3), np.zeros(3), calib.matrix, swapped)
    assert np.abs(wrong.reshape(2) - [1835.689453, 1206.290039]).max() > 1e-2


def test_generated_mjpg_frames_timestamps_and_offset(tmp_path: Path) -> None:
    frames = jpeg_frames(4)
    # A start offset with a sub-microsecond part: the SDK divides each term by 1000 first.
    path = write_k4a_mkv(
        tmp_path / "a.mkv", frames, start_offset_ns=1_234_567_891, first_block_us=7
    )
    camera = KinectPlayback(path, backend="pyav")
    camera.start()
    try:
        got = _read_all(camera)
        assert [f.data for f in got] == frames
        assert [f.index for f in got] == [0, 1, 2, 3]
        assert [f.device_time_us for f in got] == [7 + 33_333 * i + 1_234_567 for i in range(4)]
        assert camera.session_meta()["fps"] == 30.0
        assert camera.truncation is None
    finally:
        camera.stop()


def test_generated_bgra_1080p(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    images = [rng.integers(0, 255, (1080, 1920, 4), dtype=np.uint8).tobytes() for _ in range(2)]
    path = write_k4a_mkv(tmp_path / "b.mkv", images, fourcc="BGRA", width=1920, height=1080, fps=15)
    camera = KinectPlayback(path, backend="pyav")
    camera.start()
    try:
        got = _read_all(camera)
        assert [f.data for f in got] == images
        assert all((f.encoding, f.width, f.height) == ("bgra", 1920, 1080) for f in got)
        assert got[1].device_time_us - got[0].device_time_us == 66_666
        calib_1080 = camera.calibration()
        assert camera.session_meta()["color_mode"] == "BGRA_1080P"
    finally:
        camera.stop()
    # A capture records JPEG frames only: as its camera, a BGRA recording is refused at start.
    with pytest.raises(DeviceError, match=rf"^Kinect recording {path}: BGRA frames; a capture"):
        KinectPlayback(path, clock=TwinClock(), backend="pyav").start()
    # The same unitized model: 1080P is 720P's pixel grid scaled by 1.5 (corner convention).
    k720 = color_calibration(real_calibration_json(), 1280, 720).matrix
    k1080 = calib_1080.matrix
    assert k1080[0, 0] == pytest.approx(k720[0, 0] * 1.5, rel=1e-5)
    assert k1080[0, 2] + 0.5 == pytest.approx((k720[0, 2] + 0.5) * 1.5, rel=1e-5)
    assert k1080[1, 2] + 0.5 == pytest.approx((k720[1, 2] + 0.5) * 1.5, rel=1e-5)


@pytest.mark.parametrize(
    ("attachment", "calibration", "problem"),
    [
        (False, None, "no calibration.json attachment"),
        (True, b'{"CalibrationInformation": {"Cameras": [', "unreadable calibration.json"),
        (True, b'{"CalibrationInformation": {"Cameras": []}}', "no CALIBRATION_CameraLocationPV0"),
    ],
)
def test_no_intrinsics_leaves_the_frames_readable(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, attachment, calibration, problem
) -> None:
    frames = jpeg_frames(2)
    path = write_k4a_mkv(tmp_path / "c.mkv", frames, attachment=attachment, calibration=calibration)
    camera = KinectPlayback(path, backend="pyav")
    with caplog.at_level(logging.WARNING):
        camera.start()
    try:
        assert any(
            str(path) in r.getMessage()
            and problem in r.getMessage()
            and "no intrinsics" in r.getMessage()
            for r in caplog.records
        )
        assert [f.data for f in _read_all(camera)] == frames
        with pytest.raises(DeviceError, match=rf"{path}: no intrinsics \(.*{problem}"):
            camera.calibration()
        assert camera.session_meta()["intrinsics"] is False
    finally:
        camera.stop()


def test_a_truncated_file_keeps_the_frames_before_the_cut(tmp_path: Path) -> None:
    frames = jpeg_frames(5)
    path = write_k4a_mkv(tmp_path / "d.mkv", frames)
    whole = path.read_bytes()
    path.write_bytes(whole[: len(whole) - len(frames[-1]) // 2])  # into the last block
    camera = KinectPlayback(path, backend="pyav")
    camera.start()
    try:
        assert [f.data for f in _read_all(camera)] == frames[:4]
        assert camera.truncation is not None and "cut at" in camera.truncation
        assert f"of {len(whole)} bytes, after 4 colour frames" in camera.truncation
    finally:
        camera.stop()


def test_a_file_k4arecorder_never_closed_is_read_and_said_so(tmp_path: Path) -> None:
    frames = jpeg_frames(3)
    path = write_k4a_mkv(tmp_path / "open.mkv", frames, closed=False)
    camera = KinectPlayback(path, backend="pyav")
    camera.start()
    try:
        assert [f.data for f in _read_all(camera)] == frames
        assert camera.truncation == (
            "never closed by k4arecorder (the Segment's size is unknown), after 3 colour frames"
        )
    finally:
        camera.stop()


def test_paced_replay_plays_on_the_clock_then_stops_like_a_camera(tmp_path: Path) -> None:
    frames = jpeg_frames(3)
    path = write_k4a_mkv(tmp_path / "e.mkv", frames, first_block_us=500_000)
    whole = path.read_bytes()
    path.write_bytes(whole[:-100])
    clock = TwinClock(start_ns=5_000_000_000)
    camera = KinectPlayback(path, clock=clock, backend="pyav")
    camera.start()
    try:
        first = camera.read(timeout_s=0.0)
        assert first is not None and first.host_time_ns == 5_000_000_000
        assert camera.read(timeout_s=0.0) is None  # the next one is 33 ms away
        assert clock.now_ns() == 5_000_000_000  # a zero timeout does not wait
        second = camera.read(timeout_s=0.1)
        assert second is not None and second.host_time_ns == 5_000_000_000 + 33_333_000
        assert clock.now_ns() == second.host_time_ns  # waited until it was due
        assert second.device_time_us - first.device_time_us == 33_333
        with pytest.raises(
            DeviceError,
            match=rf"{path}: ended after 2 frames \(cut at .*: the replayed camera has stopped",
        ):
            camera.read(timeout_s=1.0)
    finally:
        camera.stop()


def _refusal(path: Path) -> str:
    with pytest.raises(DeviceError) as info:
        KinectPlayback(path, backend="pyav").start()
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


def test_a_recording_without_a_colour_track(tmp_path: Path) -> None:
    path = write_k4a_mkv(tmp_path / "f.mkv", [b"\0" * 64], color_track=False)
    assert "no colour track (tracks: DEPTH" in _refusal(path)


def test_unsupported_colour_modes_are_named(tmp_path: Path) -> None:
    nv12 = write_k4a_mkv(tmp_path / "nv12.mkv", [b"\0" * 1382400], fourcc="NV12")
    assert "colour mode NV12_720P (NV12 1280x720) is not supported; expected MJPG or BGRA" in (
        _refusal(nv12)
    )
    frames = jpeg_frames(1, 2048, 1536)
    four_three = write_k4a_mkv(tmp_path / "43.mkv", frames, width=2048, height=1536)
    assert "colour mode MJPG_1536P (MJPG 2048x1536) is not supported" in _refusal(four_three)


def test_files_that_are_not_k4arecorder_recordings(tmp_path: Path) -> None:
    import av

    plain = tmp_path / "plain.mkv"  # Matroska from FFmpeg's own muxer: no K4A_* tags
    with av.open(str(plain), "w", format="matroska") as out:
        stream = out.add_stream("mjpeg", rate=30)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuvj420p"
        frame = av.VideoFrame.from_ndarray(np.zeros((48, 64, 3), np.uint8), format="rgb24")
        for packet in stream.encode(frame.reformat(format="yuvj420p")):
            out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    assert "not a k4arecorder file: no K4A_* tags" in _refusal(plain)
    jpeg = tmp_path / "frame.mkv"
    jpeg.write_bytes(jpeg_frames(1, 64, 48)[0])
    assert "expected Matroska" in _refusal(jpeg)
    text = tmp_path / "notes.mkv"
    text.write_text("not a video\n")
    assert "not a Matroska file k4arecorder wrote" in _refusal(text)
    assert "no such file" in _refusal(tmp_path / "missing.mkv")


def test_pyk4a_and_pyav_read_the_real_recording_alike() -> None:
    pyk4a = pytest.importorskip("pyk4a", reason="pyk4a (the Azure Kinect SDK) is not installed")
    assert "STAND-IN" not in (pyk4a.__doc__ or "")
    got = {}
    for backend in ("pyk4a", "pyav"):
        camera = KinectPlayback(REAL_RECORDING, backend=backend)
        camera.start()
        try:
            got[backend] = (_read_all(camera), camera.calibration(), camera.session_meta())
        finally:
            camera.stop()
    (sdk_frames, sdk_calib, sdk_meta), (av_frames, av_calib, av_meta) = got["pyk4a"], got["pyav"]
    assert {k: v for k, v in sdk_meta.items() if k != "read_by"} == {
        k: v for k, v in av_meta.items() if k != "read_by"
    }
    assert [(f.device_time_us, f.data) for f in sdk_frames] == [
        (f.device_time_us, f.data) for f in av_frames
    ]
    assert list(av_calib.K) == pytest.approx(sdk_calib.K, abs=1e-4)
    assert list(av_calib.D) == pytest.approx(sdk_calib.D, abs=1e-7)


def test_camera_mkv_composes_into_a_paced_playback() -> None:
    from pipeline.config import ConfigError, compose, validate_config
    from rig.hardware import MonotonicClock, make_hardware_rig

    base = ["rig=hardware", "rig.hardware.camera=mkv"]
    cfg = validate_config(compose([*base, f"rig.hardware.mkv_path={REAL_RECORDING}"]))
    rig = make_hardware_rig(cfg.rig)  # nothing opened yet
    assert isinstance(rig.camera, KinectPlayback) and rig.camera._path == REAL_RECORDING
    assert isinstance(rig.camera._clock, MonotonicClock)
    with pytest.raises(ConfigError, match=r"^rig\.hardware\.mkv_path: set it to the \.mkv"):
        validate_config(compose(base))
