"""Playback: a recording replayed as a rig, in recorded order, on a simulated clock."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from pipeline.recording import RecordingError, RecordingWriter
from pipeline.recording.playback import make_playback_rig
from rig.interfaces import Camera, Clock, ContactStage, DeviceError, MotorBus, SensorBoard
from tests.helpers.recording_child import jpeg_for
from tests.helpers.recordings import CAL, MS, write_session


def test_playback_replays_a_recording_in_order(tmp_path: Path, caplog) -> None:
    path = tmp_path / "s1.mcap"
    write_session(path, n_frames=10)
    rig = make_playback_rig(path)
    assert rig.kind == "playback"
    assert isinstance(rig.camera, Camera) and isinstance(rig.board, SensorBoard)
    assert isinstance(rig.motors, MotorBus) and isinstance(rig.stage, ContactStage)
    assert isinstance(rig.clock, Clock)
    rig.start()
    assert rig.camera.calibration() == CAL
    frames, samples, truth = [], [], []
    while (frame := rig.camera.read(timeout_s=0.1)) is not None:
        frames.append(frame)
        samples += rig.board.read()
        truth += rig.truth()
        assert rig.clock.now_ns() == frame.host_time_ns
        assert all(s.host_time_ns <= frame.host_time_ns for s in samples)
        assert rig.motors.read_state().host_time_ns == frame.host_time_ns
        assert rig.stage.read_state().surface == "soft"
    assert [f.data for f in frames] == [jpeg_for(i) for i in range(10)]
    assert frames[0].width == 160 and frames[0].encoding == "jpeg"
    # The loop ended on a 0.1 s wait past the last frame: the last batch is released by then.
    samples += rig.board.read()
    assert [s.seq for s in samples] == list(range(60))
    assert rig.board.stats["received"] == 60
    assert [r["theta_dip_deg"] for r in truth] == [float(i) for i in range(10)]
    # Nearest recorded state, in between two reads.
    rig.clock.sleep_until_ns(rig.clock.now_ns() + 10 * MS)
    assert rig.motors.read_state().flexor_ticks == 109
    with caplog.at_level(logging.WARNING):
        cmd = rig.motors.write_goal(1, 2)
        rig.motors.write_goal(3, 4)
        rig.stage.move_to(1.0)
    assert (cmd.flexor_ticks, cmd.extensor_ticks, cmd.clamped) == (1, 2, False)
    assert sum("ignores motor goals" in r.message for r in caplog.records) == 1
    assert rig.motors.read_state().flexor_ticks == 109  # nothing moved
    rig.stop()


def test_playback_of_a_recording_without_motors(tmp_path: Path) -> None:
    path = tmp_path / "frames_only.mcap"
    with RecordingWriter(path, session="f") as w:
        w.write_event(5, "info", "only an event")
    rig = make_playback_rig(path)
    rig.start()
    assert rig.camera.read(timeout_s=0.5) is None
    assert rig.clock.now_ns() == 5 + 500 * MS  # a camera wait advances the simulated clock
    assert rig.board.read() == [] and rig.truth is None
    with pytest.raises(DeviceError, match="topic /motors/state has no messages"):
        rig.motors.read_state()
    with pytest.raises(DeviceError, match="/camera/calibration"):
        rig.camera.calibration()
    rig.stop()
    with pytest.raises(RecordingError, match="no such recording"):
        make_playback_rig(tmp_path / "missing.mcap")
