"""A k4arecorder recording as the camera of a hardware capture (``rig.hardware.camera=mkv``):
the real pyserial board stream from a pty peer, motors and stage from the twin, and the camera
a recording written in k4arecorder's layout (tests/helpers/k4a_recording.py), played in real
time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline import capture
from pipeline.config import compose
from pipeline.recording import read_recording
from rig.hardware.k4a_mkv import color_calibration
from tests.helpers.k4a_recording import jpeg_frames, real_calibration_json, write_k4a_mkv
from tests.helpers.line_peers import PEER_STALL_TIMEOUT_S, GarbageBoard

#: 1.5 s of rest: the camera's part of a capture needs no motion.
PROTOCOL = ["protocol.phases=[{kind:rest,duration_s:1.5}]", "capture.progress=false"]
OFFSET_NS = 2_500_000_000


def _capture(tmp_path: Path, mkv: Path) -> dict:
    with GarbageBoard(0.0, seed=7) as board:
        cfg = compose([
            "rig=hardware", f"rig.hardware.board_port={board.port}",
            "rig.hardware.twin_devices=[motors,stage]", "rig.hardware.camera=mkv",
            f"rig.hardware.mkv_path={mkv}", f"rig.hardware.stall_timeout_s={PEER_STALL_TIMEOUT_S}",
            f"paths.raw={tmp_path}", "session=m", *PROTOCOL,
        ])  # fmt: skip
        return capture.run(cfg)


def test_a_recording_replays_as_the_camera_of_a_capture(tmp_path: Path) -> None:
    frames = jpeg_frames(90, seed=1)  # 3 s at 30 fps: longer than the protocol
    mkv = write_k4a_mkv(tmp_path / "cam.mkv", frames, start_offset_ns=OFFSET_NS)
    summary = _capture(tmp_path, mkv)
    assert summary["complete"] and summary["stopped_by"] == "completed"
    rec = read_recording(summary["path"])
    n = len(rec.frames)
    # In real time, from the first frame: the protocol's seconds of frames at least (the camera
    # starts before the loop), never more than had played by the last tick.
    assert n == summary["frames"] and summary["duration_s"] * 30 <= n + 1 < len(frames)
    assert [f.jpeg for f in rec.iter_frames()] == frames[:n]
    device_us = rec.frames["device_time_us"].to_numpy(np.int64)
    assert list(device_us) == [OFFSET_NS // 1000 + 33_333 * i for i in range(n)]
    # Host times on the capture's clock, as far apart as the device clock says.
    host_ns = rec.frames["host_time_ns"].to_numpy(np.int64)
    assert np.array_equal(np.diff(host_ns), np.diff(device_us) * 1000)
    # On the host clock of the other streams: the camera starts first, the board just after.
    board_ns = rec.board["host_time_ns"].to_numpy(np.int64)
    assert 0 < board_ns[0] - host_ns[0] < 5e9  # within the board's start timeout (3 s)
    assert host_ns[-1] <= rec.events["host_time_ns"].max()  # the capture-end event
    camera = rec.session["extra"]["camera"]
    assert camera["color_mode"] == "MJPG_720P" and camera["serial"] == "000123456789"
    assert camera["color_firmware"] == "1.6.110" and camera["path"] == str(mkv)
    expected = color_calibration(real_calibration_json(), 1280, 720)
    assert rec.calibration is not None
    assert list(rec.calibration.K) == pytest.approx(expected.K, abs=1e-6)


def test_a_camera_that_stops_mid_capture_keeps_what_was_recorded(tmp_path: Path) -> None:
    frames = jpeg_frames(15, seed=2)  # half a second, without intrinsics
    mkv = write_k4a_mkv(tmp_path / "short.mkv", frames, attachment=False)
    with pytest.raises(capture.CaptureIncomplete, match="stopped early") as info:
        _capture(tmp_path, mkv)
    summary = info.value.summary
    assert info.value.exit_code == 1 and not summary["complete"]
    assert summary["stopped_by"].startswith(f"device error: Kinect recording {mkv}: ended after")
    assert summary["path"] == str(tmp_path / "m.mcap.partial")
    rec = read_recording(summary["path"])
    assert not rec.recovered  # finished cleanly, every frame the camera gave kept
    assert [f.jpeg for f in rec.iter_frames()] == frames
    assert rec.calibration is None
    warnings = rec.events[rec.events["level"] == "warning"]["text"].tolist()
    assert any("no intrinsics (no calibration.json attachment)" in t for t in warnings)
    assert rec.truncation is not None and "stopped early (device error" in rec.truncation
