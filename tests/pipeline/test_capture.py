"""Capture on the twin: real protocol, real MCAP files, real signals and SIGKILL recovery."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from pipeline import capture
from pipeline.config import compose
from pipeline.recording import read_recording
from rig.interfaces import DeviceError
from rig.kinematics import mm_from_ticks

ROOT = Path(__file__).resolve().parents[2]

#: A short sweep: 3 s rest, then 0 -> 120 -> 0 in 40 deg steps (about 10 simulated seconds).
SHORT = [
    "protocol.phases.0.duration_s=2",
    "protocol.phases.1.cycles=1",
    "protocol.phases.1.step_deg=40",
    "protocol.phases.1.dwell_s=0.3",
    "protocol.phases.1.move_s=0.6",
]


def _cfg(tmp_path: Path, *extra: str):
    return compose([f"paths.raw={tmp_path}", "session=t", *SHORT, *extra])


@pytest.fixture(scope="module")
def short_session(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("capture")
    summary = capture.run(_cfg(tmp))
    return summary, read_recording(summary["path"])


def test_capture_writes_every_stream(short_session) -> None:
    summary, rec = short_session
    cfg = compose(SHORT)
    duration = summary["duration_s"]
    assert summary["stopped_by"] == "completed"
    assert not rec.recovered
    # Rates match the configured devices over the protocol's duration.
    assert rec.frames.shape[0] == pytest.approx(duration * cfg.rig.camera.fps, rel=0.1)
    assert rec.board.shape[0] == pytest.approx(duration * cfg.rig.board.rate_hz, rel=0.1)
    assert rec.motor_state.shape[0] == pytest.approx(duration * cfg.rig.motor.rate_hz, rel=0.05)
    assert len(rec.truth) > 0 and len(rec.stage) == len(rec.motor_state)
    assert rec.calibration is not None and rec.calibration.width == cfg.rig.camera.width
    assert rec.session["rig_kind"] == "sim" and rec.session["protocol"] == "sweep"
    assert rec.session["config"]["rig"]["seed"] == cfg.rig.seed
    assert list(rec.phases["kind"]) == ["rest", "sweep"]
    assert rec.i0_counts is not None and 0 < rec.i0_counts < 2**cfg.rig.board.adc_bits
    assert summary["clamped_commands"] == 0
    frames = list(rec.iter_frames())
    assert frames[0].jpeg[:2] == b"\xff\xd8" and len(frames) == rec.frames.shape[0]


def test_motor_commands_follow_the_sweep(short_session) -> None:
    _, rec = short_session
    cmd = rec.motor_command
    flexor_mm = mm_from_ticks(cmd["flexor_ticks"].to_numpy())
    extensor_mm = mm_from_ticks(cmd["extensor_ticks"].to_numpy())
    # Rest first, a single excursion to the 120 deg commands, and back to rest.
    assert flexor_mm[0] == 0.0 and abs(flexor_mm[-1]) < 0.05
    assert 8.0 < flexor_mm.max() < 14.0 and 8.0 < extensor_mm.max() < 14.0
    state = rec.motor_state
    lag = np.abs(state["flexor_ticks"].to_numpy() - cmd["flexor_ticks"].to_numpy())
    assert np.median(lag) < 50  # the motors follow their goals


def test_existing_session_is_refused_then_replaced(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(FileExistsError, match="overwrite=true"):
        capture.run(_cfg(tmp_path))
    assert path.read_bytes() == b"precious"
    summary = capture.run(_cfg(tmp_path, "overwrite=true"))
    assert read_recording(summary["path"]).frames.shape[0] > 0


def test_bad_session_name_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="session"):
        capture.run(compose([f"paths.raw={tmp_path}", "session=../escape", *SHORT]))


def test_device_error_ends_capture_with_data_so_far(tmp_path: Path, monkeypatch) -> None:
    real_make_rig = capture.make_rig

    def failing_rig(rig_cfg):
        rig = real_make_rig(rig_cfg)
        calls = {"n": 0}
        read_state = rig.motors.read_state

        def flaky():
            calls["n"] += 1
            if calls["n"] > 200:  # four simulated seconds in, the bus goes silent
                raise DeviceError("motor 1 on /dev/ttyUSB0: no status packet")
            return read_state()

        rig.motors.read_state = flaky
        return rig

    monkeypatch.setattr(capture, "make_rig", failing_rig)
    summary = capture.run(_cfg(tmp_path))
    assert summary["stopped_by"].startswith("device error: motor 1")
    rec = read_recording(summary["path"])
    assert not rec.recovered  # finished cleanly
    assert rec.motor_state.shape[0] == 200
    assert (rec.events["level"] == "error").any()


def _start_capture(tmp_path: Path) -> subprocess.Popen[str]:
    args = [f"paths.raw={tmp_path}", "session=k", "hydra.run.dir=" + str(tmp_path / "hydra")]
    return subprocess.Popen(
        [sys.executable, "-m", "pipeline.capture", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # tqdm's counters on the pipe: the kill test reads how far the protocol got.
        env={**os.environ, "PYTHONUNBUFFERED": "1", "FIBERCAL_PROGRESS": "bars"},
    )


def _wait_for_progress(proc: subprocess.Popen[str], partial: Path, seconds: float) -> None:
    deadline = time.monotonic() + 60
    while not partial.exists() or partial.stat().st_size < 2_000_000:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        assert time.monotonic() < deadline, "capture never started writing"
        time.sleep(0.05)
    time.sleep(seconds)


@pytest.mark.slow
def test_sigkill_loses_at_most_about_a_second(tmp_path: Path) -> None:
    proc = _start_capture(tmp_path)
    partial = tmp_path / "k.mcap.partial"
    _wait_for_progress(proc, partial, 2.0)
    proc.send_signal(signal.SIGKILL)
    _, err = proc.communicate(timeout=30)
    # tqdm's last update says how far the protocol had got and at what simulated rate.
    progress = re.findall(r"([\d.]+)/[\d.]+ \[[^\]]*?([\d.]+)s/s\]", err)
    assert progress, err[-2000:]
    reached_s, rate = (float(v) for v in progress[-1])
    rec = read_recording(partial)
    assert rec.recovered
    state_t = rec.motor_state["host_time_ns"].to_numpy()
    recovered_s = (state_t[-1] - state_t[0]) / 1e9
    # The writer closes a chunk every 0.5 s of wall clock; allow a second of capture at the
    # measured rate, plus the progress bar's own update interval (one simulated second).
    assert recovered_s >= reached_s - rate * 1.0 - 1.0
    assert rec.board.shape[0] > 0 and rec.frames.shape[0] > 0
    assert not (tmp_path / "k.mcap").exists()


@pytest.mark.slow
def test_sigterm_finishes_the_file(tmp_path: Path) -> None:
    proc = _start_capture(tmp_path)
    _wait_for_progress(proc, tmp_path / "k.mcap.partial", 0.5)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err[-2000:]
    assert "stopped: interrupted" in out
    path = tmp_path / "k.mcap"
    with path.open("rb") as f:
        assert make_reader(f).get_summary() is not None
    rec = read_recording(path)
    assert not rec.recovered and rec.frames.shape[0] > 0


class _AgeAfter:
    """The board's sample age as a hardware board reports it: fresh, then stale after n reads."""

    def __init__(self, n: int) -> None:
        self.n = n

    def last_sample_age_s(self) -> float:
        self.n -= 1
        return 0.0 if self.n > 0 else 10.0


def test_stalled_stream_stops_motors_and_ends_capture(tmp_path: Path) -> None:
    from pipeline.config import validate_config
    from pipeline.protocols import build_timeline
    from pipeline.recording import RecordingWriter
    from rig.hardware.watchdog import StallWatchdog
    from rig.sim import make_sim_rig

    cfg = validate_config(compose(SHORT))
    rig = make_sim_rig(cfg.rig)
    timeline = build_timeline(cfg.protocol, cfg.rig.finger, 0)
    watchdog = StallWatchdog(_AgeAfter(100), rig.motors, timeout_s=0.5)
    with RecordingWriter(tmp_path / "w.mcap", session="w") as writer:
        rig.start()
        stats = capture.run_protocol(rig, timeline, writer, 50.0, watchdog=watchdog, progress=False)
        rig.stop()
    assert watchdog.tripped.is_set()
    assert stats.stopped_by.startswith("device error: sensor stream stalled")
    assert stats.motor_states == 99
