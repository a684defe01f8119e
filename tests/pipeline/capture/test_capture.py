"""Capture on the twin: real protocol, real MCAP files, real signals and SIGKILL recovery."""

from __future__ import annotations

import errno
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
from tests.helpers.settings import SHORT_CAPTURE as SHORT

ROOT = Path(__file__).resolve().parents[3]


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
    assert rec.session["rig_kind"] == "twin" and rec.session["protocol"] == "sweep"
    assert rec.session["config"]["rig"]["seed"] == cfg.rig.seed
    assert list(rec.phases["kind"]) == ["rest", "sweep"]
    assert rec.i0_counts is not None and 0 < rec.i0_counts < 2**cfg.rig.board.adc_bits
    assert summary["clamped_commands"] == 0
    frames = list(rec.iter_frames())
    assert frames[0].jpeg[:2] == b"\xff\xd8" and len(frames) == rec.frames.shape[0]


def _chunk_spans(path: Path) -> list[tuple[int, int]]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return [(c.message_start_time, c.message_end_time) for c in summary.chunk_indexes]


def test_chunks_close_on_the_rigs_clock_and_repeat_on_every_run(
    short_session, tmp_path: Path
) -> None:
    # The twin runs many times faster than real time: on the host's wall clock a chunk would
    # span seconds of session, cut wherever the machine's load put the 0.5 s mark.
    summary, _ = short_session
    spans = _chunk_spans(summary["path"])
    assert len(spans) > 5
    tick_ns = int(1e9 / compose(SHORT).rig.motor.rate_hz)
    for start, end in spans[:-1]:
        assert end - start <= 0.5e9 + tick_ns
    again = capture.run(_cfg(tmp_path))
    # Messages are log-time stamped on the rig's clock: the same chunks on every run (their
    # bytes differ only in /session/meta, which holds the wall time and the output path).
    assert _chunk_spans(again["path"]) == spans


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
    (tmp_path / "t.mcap").write_bytes(b"precious")
    with pytest.raises(capture.CaptureIncomplete, match="stopped early") as info:
        capture.run(_cfg(tmp_path, "overwrite=true"))
    summary = info.value.summary
    assert info.value.exit_code == 1 and not summary["complete"]
    assert summary["stopped_by"].startswith("device error: motor 1")
    # The failed capture keeps its own name; the existing session is not replaced.
    assert summary["path"] == str(tmp_path / "t.mcap.partial")
    assert (tmp_path / "t.mcap").read_bytes() == b"precious"
    rec = read_recording(summary["path"])
    assert not rec.recovered  # finished cleanly
    assert rec.motor_state.shape[0] == 200
    assert (rec.events["level"] == "error").any()
    # The summary says what was recorded (200 ticks at 50 Hz), not the protocol's duration.
    assert summary["duration_s"] == pytest.approx(199 / 50.0)
    assert summary["protocol_duration_s"] > summary["duration_s"] + 1.0
    assert rec.truncation is not None and "stopped early (device error" in rec.truncation
    # A rerun says what happened to the capture it will not overwrite.
    (tmp_path / "t.mcap").unlink()
    with pytest.raises(FileExistsError, match=r"it stopped on: .*motor 1 on /dev/ttyUSB0"):
        capture.run(_cfg(tmp_path))


def test_rig_that_fails_to_start_leaves_no_partial(tmp_path: Path, monkeypatch) -> None:
    real_make_rig = capture.make_rig

    def dead_rig(rig_cfg):
        rig = real_make_rig(rig_cfg)

        def start() -> None:
            raise DeviceError("Azure Kinect: no device connected")

        rig.start = start
        return rig

    monkeypatch.setattr(capture, "make_rig", dead_rig)
    with pytest.raises(DeviceError, match="no device connected"):
        capture.run(_cfg(tmp_path))
    # Nothing was recorded, so no .partial is left to blame on the next run, nor a lock file.
    assert not (tmp_path / "t.mcap.partial").exists() and not (tmp_path / "t.mcap").exists()
    assert not (tmp_path / "t.mcap.lock").exists()


def test_a_second_capture_of_the_session_is_refused_while_one_runs(tmp_path: Path) -> None:
    # The lock is held by another process (flock locks are per open file, so a child).
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl, sys, time; f = open(sys.argv[1], 'a+'); "
            "fcntl.flock(f, fcntl.LOCK_EX); f.write('4242'); f.flush(); print('held', flush=True); "
            "time.sleep(60)",
            str(tmp_path / "t.mcap.lock"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(capture.CaptureBusy, match="pid 4242"):
            capture.run(_cfg(tmp_path, "overwrite=true"))
        assert not (tmp_path / "t.mcap.partial").exists()
        assert (tmp_path / "t.mcap.lock").read_text() == "4242"  # the holder's, left alone
    finally:
        holder.kill()
        holder.wait()
    # The lock dies with its holder: the next capture runs.
    assert capture.run(_cfg(tmp_path))["complete"]


def _start_capture(tmp_path: Path, *extra: str) -> subprocess.Popen[str]:
    args = [f"paths.raw={tmp_path}", "session=k", "hydra.run.dir=" + str(tmp_path / "hydra")]
    args += list(extra)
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
    # The writer closes a chunk every 0.5 s of the rig's (simulated) clock; allow a second of
    # capture at the measured rate, plus the progress bar's own update interval (one simulated
    # second).
    assert recovered_s >= reached_s - rate * 1.0 - 1.0
    assert rec.board.shape[0] > 0 and rec.frames.shape[0] > 0
    assert not (tmp_path / "k.mcap").exists()


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_keeps_the_partial_and_the_old_recording(tmp_path: Path, signum: int) -> None:
    old = tmp_path / "k.mcap"
    old.write_bytes(b"the good recording")
    proc = _start_capture(tmp_path, "overwrite=true")
    partial = tmp_path / "k.mcap.partial"
    _wait_for_progress(proc, partial, 0.5)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=30)
    name = signal.Signals(signum).name
    assert proc.returncode == 128 + signum, err[-2000:]
    assert f"stopped: interrupted by {name}" in out
    assert f"error: capture of k stopped early (interrupted by {name})" in err
    assert "k.mcap was not replaced" in err and "Traceback" not in err
    assert old.read_bytes() == b"the good recording"
    with partial.open("rb") as f:
        assert make_reader(f).get_summary() is not None  # finished, recoverable
    rec = read_recording(partial)
    assert not rec.recovered and rec.frames.shape[0] > 0
    assert rec.truncation is not None and f"interrupted by {name}" in rec.truncation
    # The summary line gives the recorded duration, short of the protocol's.
    recorded, planned = (float(v) for v in re.findall(r"([\d.]+) s of ([\d.]+) s", out)[0])
    state_t = rec.motor_state["host_time_ns"].to_numpy()
    # The summary rounds to 0.1 s; the signal may land between a tick's state and its count.
    assert recorded == pytest.approx((state_t[-1] - state_t[0]) / 1e9, abs=0.05 + 1 / 50 + 1e-9)
    assert recorded < planned


class _AgeAfter:
    """The board's sample age as a hardware board reports it: fresh, then stale after n reads."""

    def __init__(self, n: int) -> None:
        self.n = n

    def last_sample_age_s(self) -> float:
        self.n -= 1
        return 0.0 if self.n > 0 else 10.0


def test_stalled_stream_stops_motors_and_ends_capture(tmp_path: Path) -> None:
    from pipeline.capture.protocols import build_timeline
    from pipeline.config import validate_config
    from pipeline.recording import RecordingWriter
    from rig.hardware.watchdog import StallWatchdog
    from rig.twin import make_twin_rig

    cfg = validate_config(compose(SHORT))
    rig = make_twin_rig(cfg.rig)
    timeline = build_timeline(cfg.protocol, cfg.rig.finger, 0)
    watchdog = StallWatchdog(_AgeAfter(100), rig.motors, timeout_s=0.5)
    with RecordingWriter(tmp_path / "w.mcap", session="w") as writer:
        rig.start()
        stats = capture.run_protocol(rig, timeline, writer, 50.0, watchdog=watchdog, progress=False)
        rig.stop()
    assert watchdog.tripped.is_set()
    assert stats.stopped_by.startswith("device error: sensor stream stalled")
    assert stats.motor_states == 99


class _FullDisk:
    """The capture's file on a disk that fills after ``room`` bytes: writes then fail with
    ENOSPC, as the OS reports it (an injected fault: a real full filesystem needs a mount)."""

    def __init__(self, file, room: int) -> None:
        self._file, self._room = file, room

    def write(self, data) -> int:
        if self._file.tell() + len(data) > self._room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._file.write(data)

    def __getattr__(self, name: str):
        return getattr(self._file, name)


def test_a_full_disk_keeps_what_fit_and_the_old_recording(tmp_path: Path, monkeypatch) -> None:
    from pipeline.recording import writer as recording_writer

    real_open = open
    monkeypatch.setattr(
        recording_writer,
        "open",
        lambda *a, **k: _FullDisk(real_open(*a, **k), 12_000_000),
        raising=False,
    )
    (tmp_path / "t.mcap").write_bytes(b"precious")
    with pytest.raises(
        OSError, match=r"capture of t failed writing .*t\.mcap\.partial \(No space"
    ) as info:
        capture.run(_cfg(tmp_path, "overwrite=true"))
    assert info.value.errno == errno.ENOSPC and "t.mcap was not replaced" in str(info.value)
    assert (tmp_path / "t.mcap").read_bytes() == b"precious"
    rec = read_recording(tmp_path / "t.mcap.partial")
    # Every whole chunk before the fault (chunks close at 4 MB here): about half the frames.
    assert 50 < rec.frames.shape[0] < 278
    assert rec.truncation is not None


def test_a_playback_replays_its_own_protocol_and_never_more_than_it_holds(
    short_session, tmp_path: Path
) -> None:
    src_summary, src = short_session
    play = [f"paths.raw={tmp_path}", "rig=playback", "capture.progress=false"]
    # Under the default protocol (sweep, 151 s), not the short one it was recorded with.
    summary = capture.run(compose([*play, "session=re", f"rig.playback_path={src.path}"]))
    assert summary["protocol_duration_s"] == src_summary["protocol_duration_s"]
    assert summary["duration_s"] == src_summary["duration_s"] and summary["complete"]
    assert summary["motor_states"] == src.motor_state.shape[0]
    assert "replayed with the protocol it was recorded with" in summary["replayed"]
    assert "not protocol=sweep (151.0 s)" in summary["replayed"]
    assert "replay: " in capture.format_summary(summary)
    # A source cut short (the tail of its file lost): the replay stops where the source does.
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(Path(src.path).read_bytes()[: Path(src.path).stat().st_size // 3])
    held = read_recording(cut)
    held_s = (held.motor_state["host_time_ns"].max() - held.time_span_ns[0]) / 1e9
    with pytest.raises(capture.CaptureIncomplete, match="end of the replayed recording") as info:
        capture.run(compose([*play, "session=re2", f"rig.playback_path={cut}"]))
    s = info.value.summary
    assert s["duration_s"] <= held_s + 1e-9 and s["motor_states"] <= held.motor_state.shape[0]
    assert s["duration_s"] < src_summary["duration_s"] and not s["complete"]
