"""UvcCamera through the real cv2.VideoCapture, on small MJPG .avi files (the FFMPEG backend
runs the same calls a V4L2 device gets); what only a real webcam shows is in docs/hardware.md."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from rig.config import CameraConfig, ColorControls, RigConfig, UvcConfig, load_rig_config
from rig.hardware import make_hardware_rig
from rig.hardware.uvc import UvcCamera, fourcc_text, load_intrinsics, uvc_source
from rig.interfaces import Camera, CameraCalibration, DeviceError

N_FRAMES = 6


def write_video(
    path: Path, *, fourcc: str = "MJPG", size: tuple[int, int] = (1280, 720), fps: float = 30.0
) -> Path:
    """``N_FRAMES`` frames, frame i filled with grey level 40 i (so each is told apart)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
    assert writer.isOpened()
    for i in range(N_FRAMES):
        writer.write(np.full((size[1], size[0], 3), 40 * i, np.uint8))
    writer.release()
    return path


def write_intrinsics(path: Path, width: int = 1280, height: int = 720) -> Path:
    k = [900.0, 0.0, width / 2, 0.0, 900.0, height / 2, 0.0, 0.0, 1.0]
    doc = {"width": width, "height": height, "K": k, "D": [0.1, -0.2, 0.0, 0.0, 0.05]}
    path.write_text(json.dumps({**doc, "distortion_model": "plumb_bob"}))
    return path


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_video(tmp_path_factory.mktemp("uvc") / "mjpg.avi")


@pytest.fixture
def camera_cfg() -> CameraConfig:
    """The rig's camera (1280x720 MJPG at 30 fps) without colour controls: a file has none."""
    return dataclasses.replace(load_rig_config("hardware").camera, controls=None)


def uvc_cfg(device: Path | str, tmp_path: Path, **kw) -> UvcConfig:
    return UvcConfig(
        device=str(device), intrinsics_path=str(write_intrinsics(tmp_path / "k.json")), **kw
    )


def read_all(camera: UvcCamera) -> tuple[list, str]:
    frames = []
    while True:
        try:
            frame = camera.read(timeout_s=2.0)
        except DeviceError as exc:
            return frames, str(exc)
        assert frame is not None, "a file gives its frames without waiting"
        frames.append(frame)


def test_frames_are_the_files_jpeg_bytes_with_their_timestamps(
    video: Path, camera_cfg: CameraConfig, tmp_path: Path
) -> None:
    camera = UvcCamera(camera_cfg, uvc_cfg(video, tmp_path), backend="ffmpeg")
    assert isinstance(camera, Camera)
    t0 = time.monotonic_ns()
    camera.start()
    try:
        frames, stopped = read_all(camera)
        t1 = time.monotonic_ns()
        meta = camera.session_meta()
        calib = camera.calibration()
    finally:
        camera.stop()
    assert len(frames) == N_FRAMES
    assert stopped == f"UVC camera {video}: no frame after frame {N_FRAMES}"
    blob = video.read_bytes()
    for i, f in enumerate(frames):
        assert (f.index, f.encoding, f.width, f.height) == (i, "jpeg", 1280, 720)
        assert f.data[:2] == b"\xff\xd8" and f.data in blob  # the stored JPEG, not a re-encode
        pixels = cv2.imdecode(np.frombuffer(f.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        assert abs(float(pixels.mean()) - 40 * i) < 3
        assert f.device_time_us == pytest.approx(i * 1e6 / 30.0, abs=1)  # the buffer's own time
        assert t0 <= f.host_time_ns <= t1  # received on the host's monotonic clock
    assert [f.host_time_ns for f in frames] == sorted(f.host_time_ns for f in frames)
    assert meta["jpeg"] == "device" and meta["fourcc"] == "MJPG"
    assert (meta["width"], meta["height"], meta["fps"]) == (1280, 720, 30.0)
    assert meta["controls"] == {"exposure": "auto", "white_balance": "auto"}
    assert calib.K[0] == 900.0 and calib.width == 1280 and len(calib.D) == 5
    with pytest.raises(DeviceError, match="read while stopped"):
        camera.read()


@pytest.mark.parametrize(
    ("kw", "gives"),
    [
        ({"size": (640, 480)}, "MJPG 640x480 at 30 fps"),
        ({"fps": 15.0}, "MJPG 1280x720 at 15 fps"),
        ({"fourcc": "FMP4"}, "FMP4 1280x720 at 30 fps"),
    ],
)
def test_a_camera_that_will_not_give_mjpg_720p30_is_refused_naming_what_it_gives(
    kw: dict, gives: str, camera_cfg: CameraConfig, tmp_path: Path
) -> None:
    path = write_video(tmp_path / "other.avi", **kw)
    camera = UvcCamera(camera_cfg, uvc_cfg(path, tmp_path), backend="ffmpeg")
    with pytest.raises(DeviceError) as err:
        camera.start()
    assert str(err.value).startswith(
        f"UVC camera {path}: asked for MJPG 1280x720 at 30 fps, it gives {gives}"
    )
    assert "\n" not in str(err.value)


def test_a_device_that_does_not_exist_is_one_line_naming_it(
    camera_cfg: CameraConfig, tmp_path: Path
) -> None:
    for device, name in (("/dev/video97", "/dev/video97"), ("97", "/dev/video97")):
        with pytest.raises(DeviceError, match=f"^UVC camera {name}: no such device"):
            UvcCamera(camera_cfg, uvc_cfg(device, tmp_path)).start()
    # A device node that exists but is no camera, through the real V4L2 backend.
    with pytest.raises(DeviceError, match=r"^UVC camera /dev/null: cannot open it"):
        UvcCamera(camera_cfg, uvc_cfg("/dev/null", tmp_path)).start()
    with pytest.raises(DeviceError, match=r"rig\.hardware\.uvc\.device: 'webcam' is neither"):
        UvcCamera(camera_cfg, uvc_cfg("webcam", tmp_path)).start()
    with pytest.raises(DeviceError, match="no such file"):
        UvcCamera(camera_cfg, uvc_cfg(tmp_path / "x.avi", tmp_path), backend="ffmpeg").start()
    assert uvc_source("2") == 2 and uvc_source("/dev/v4l/by-id/usb-x") == "/dev/v4l/by-id/usb-x"
    assert fourcc_text(cv2.VideoWriter_fourcc(*"MJPG")) == "MJPG" and fourcc_text(0) == "?"


def test_controls_a_backend_refuses_name_the_control_and_the_key(
    video: Path, camera_cfg: CameraConfig, tmp_path: Path
) -> None:
    # A video file has no exposure: the refusal a webcam without manual exposure gets.
    cfg = dataclasses.replace(camera_cfg, controls=ColorControls(exposure_us=10000))
    with pytest.raises(DeviceError) as err:
        UvcCamera(cfg, uvc_cfg(video, tmp_path), backend="ffmpeg").start()
    assert str(err.value) == (
        f"UVC camera {video}: refuses auto_exposure = 1 (CAP_PROP_AUTO_EXPOSURE); set "
        "rig.camera.controls.exposure_us=null to leave the camera's own setting"
    )
    cfg = dataclasses.replace(camera_cfg, controls=ColorControls(white_balance_k=4500))
    with pytest.raises(DeviceError, match=r"refuses auto_white_balance = 0 .*white_balance_k=null"):
        UvcCamera(cfg, uvc_cfg(video, tmp_path), backend="ffmpeg").start()


def test_intrinsics_missing_or_for_another_size_are_refused_at_start(
    video: Path, camera_cfg: CameraConfig, tmp_path: Path
) -> None:
    missing = UvcConfig(device=str(video), intrinsics_path=str(tmp_path / "none.json"))
    with pytest.raises(DeviceError, match=r"none\.json: no camera intrinsics; run make camera-"):
        UvcCamera(camera_cfg, missing, backend="ffmpeg").start()
    other = write_intrinsics(tmp_path / "vga.json", 640, 480)
    with pytest.raises(DeviceError, match=r"vga\.json: intrinsics for 640x480, the camera gives"):
        load_intrinsics(other, 1280, 720)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(DeviceError, match=r"bad\.json: not a camera intrinsics file"):
        load_intrinsics(tmp_path / "bad.json", 1280, 720)
    calib = load_intrinsics(write_intrinsics(tmp_path / "ok.json"), 1280, 720)
    assert isinstance(calib, CameraCalibration) and calib.distortion_model == "plumb_bob"


def test_hardware_rig_takes_the_uvc_camera_from_config(hw_cfg: RigConfig) -> None:
    assert hw_cfg.hardware is not None
    hw = dataclasses.replace(hw_cfg.hardware, camera="uvc")
    rig = make_hardware_rig(dataclasses.replace(hw_cfg, hardware=hw))
    assert isinstance(rig.camera, UvcCamera)


def test_a_camera_that_stops_mid_capture_keeps_what_was_recorded(
    video: Path, camera_cfg: CameraConfig, tmp_path: Path
) -> None:
    from pipeline import capture
    from pipeline.capture.protocols import build_timeline
    from pipeline.config import compose, validate_config
    from pipeline.recording import RecordingWriter, read_recording
    from rig.twin import make_twin_rig

    cfg = validate_config(compose([]))
    rig = make_twin_rig(cfg.rig)
    camera = rig.camera = UvcCamera(camera_cfg, uvc_cfg(video, tmp_path), backend="ffmpeg")
    timeline = build_timeline(cfg.protocol, cfg.rig.finger, 0)
    out = tmp_path / "stopped.mcap"
    with RecordingWriter(out, session="stopped") as writer:
        rig.start()
        # The file's frames are all read before the loop starts (the twin's loop runs on
        # simulated time and could otherwise finish first): the camera stops mid-protocol.
        assert camera._thread is not None
        camera._thread.join(timeout=30.0)
        try:
            writer.write_session_meta(
                0, rig_name="t", rig_kind="twin", protocol="sweep", extra=capture._camera_meta(rig)
            )
            stats = capture.run_protocol(rig, timeline, writer, 50.0, progress=False)
        finally:
            rig.stop()
    assert stats.stopped_by == f"device error: UVC camera {video}: no frame after frame {N_FRAMES}"
    assert stats.frames == N_FRAMES
    rec = read_recording(out)
    assert len(rec.frames) == N_FRAMES  # every frame the camera gave is in the file
    assert rec.session["extra"]["camera"]["fourcc"] == "MJPG"
