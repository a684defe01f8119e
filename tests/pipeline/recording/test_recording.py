"""The MCAP recording: round trip, Foxglove compatibility, crash recovery, signals, bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from pipeline.recording import (
    RecordingError,
    RecordingInterrupted,
    RecordingWriter,
    finish_on_signals,
    read_recording,
)
from pipeline.recording import records as rec
from rig.interfaces import (
    BoardSample,
    ColorFrame,
)
from tests.helpers.recording_child import jpeg_for
from tests.helpers.recordings import CAL, MS, write_session

ROOT = Path(__file__).resolve().parents[3]
CHILD = ROOT / "tests" / "helpers" / "recording_child.py"


def test_round_trip_every_topic(tmp_path: Path) -> None:
    path = tmp_path / "s1.mcap"
    jpegs = write_session(path)
    r = read_recording(path)
    assert not r.recovered and r.warnings == []
    assert list(r.board.columns) == list(rec.BOARD_FIELDS)
    assert len(r.board) == 120 and r.board["seq"].tolist() == list(range(120))
    assert r.board["photodiode_counts"].iloc[:6].tolist() == [500, 501, 502, 503, 504, 505]
    assert len(r.motor_state) == 20 and r.motor_state["flexor_ticks"].iloc[-1] == 119
    assert r.motor_command["clamped"].sum() == 1
    assert r.stage["surface"].unique().tolist() == ["soft"]
    assert r.truth["theta_dip_deg"].tolist() == [float(i) for i in range(20)]
    assert r.phases["kind"].tolist() == ["rest", "sweep"]
    assert r.i0_counts == 812.5
    assert r.session["session"] == "s1" and r.session["config"] == {"a": 1}
    assert r.session["schema_version"] == rec.SCHEMA_VERSION
    assert r.calibration == CAL
    frames = list(r.iter_frames())
    assert [f.jpeg for f in frames] == jpegs  # bytes exactly as given: never re-encoded
    assert [f.index for f in frames] == list(range(20))
    assert frames[2].device_time_us == 1000 + 66_000 and frames[2].host_time_ns == 99 * MS
    # Board samples are logged at their own host times: the last one 25 ms after its frame.
    assert r.time_span_ns == (0, 685 * MS)


def test_foxglove_schemas_and_any_reader(tmp_path: Path) -> None:
    path = tmp_path / "s1.mcap"
    jpegs = write_session(path, n_frames=3)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.chunk_count >= 1
        by_topic = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert by_topic[rec.TOPIC_COLOR].name == "foxglove.CompressedImage"
        assert by_topic[rec.TOPIC_CALIBRATION].name == "foxglove.CameraCalibration"
        assert {s.encoding for s in by_topic.values()} == {"protobuf", "jsonschema"}
        for channel in summary.channels.values():
            spec = rec.TOPICS[channel.topic]
            assert channel.message_encoding == spec.message_encoding
        images = [d for _, c, _, d in reader.iter_decoded_messages(topics=[rec.TOPIC_COLOR])]
    assert [m.data for m in images] == jpegs and images[0].format == "jpeg"
    assert cv2.imdecode(np.frombuffer(images[0].data, np.uint8), cv2.IMREAD_COLOR).shape == (
        120,
        160,
        3,
    )
    for spec in rec.TOPICS.values():
        if spec.schema_encoding == "jsonschema":
            assert json.loads(spec.schema_data)["type"] == "object"


def test_truncated_anywhere_recovers_a_prefix(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    # A tiny chunk size makes many chunks, so cuts land inside and between them.
    write_session(full, n_frames=30, chunk_size=4096)
    data = full.read_bytes()
    reference = read_recording(full)
    ref_board = reference.board["seq"].tolist()
    previous = -1
    for cut in np.linspace(64, len(data) - 1, 25).astype(int):
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(data[:cut])
        r = read_recording(part)
        assert r.recovered
        seqs = r.board["seq"].tolist()
        assert seqs == ref_board[: len(seqs)]
        assert len(seqs) >= previous
        previous = len(seqs)
        assert [f.jpeg for f in r.iter_frames()] == [jpeg_for(i) for i in range(len(r.frames))]
    assert previous > 0.8 * len(ref_board)


def test_corrupt_chunk_is_skipped_with_a_warning(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    write_session(path, n_frames=30, chunk_size=4096, compression="none")
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 16] = b"\x00" * 16
    path.write_bytes(bytes(data))
    r = read_recording(path)
    assert r.warnings and "corrupt chunk" in r.warnings[0]
    assert 0 < len(r.frames) < 30


def test_writer_flushes_by_wall_clock_age(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    w = RecordingWriter(path, session="s", flush_interval_s=0.05)
    w.write_board([BoardSample(0, 0, 1, 500, 0.0, 0.0)])
    time.sleep(0.06)
    w.write_board([BoardSample(1, 5000, 2, 500, 0.0, 0.0)])  # closes the chunk: both on disk
    r = read_recording(path)  # the writer is still open: no footer yet
    assert r.recovered and r.board["seq"].tolist() == [0, 1]
    w.write_board([BoardSample(2, 10000, 3, 500, 0.0, 0.0)])
    w.flush()
    assert read_recording(path).board["seq"].tolist() == [0, 1, 2]
    w.close()
    w.close()  # idempotent
    with pytest.raises(RecordingError, match="closed"):
        w.write_event(4, "info", "late")


def _start_child(tmp_path: Path) -> tuple[subprocess.Popen, Path, Path]:
    out, side = tmp_path / "crash.mcap", tmp_path / "side.log"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, str(CHILD), str(out), str(side)], env=env)
    deadline = time.monotonic() + 20
    while not (side.exists() and side.read_text().startswith("ready")):
        assert proc.poll() is None and time.monotonic() < deadline, "child did not start"
        time.sleep(0.05)
    return proc, out, side


def _side_log(side: Path) -> list[tuple[int, int]]:
    lines = side.read_text().splitlines()[1:]
    return [tuple(map(int, ln.split())) for ln in lines if len(ln.split()) == 2]


@pytest.mark.slow
def test_sigkill_loses_at_most_about_one_second(tmp_path: Path) -> None:
    proc, out, side = _start_child(tmp_path)
    time.sleep(2.7)
    kill_ns = time.monotonic_ns()  # CLOCK_MONOTONIC is shared by both processes
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    sent = _side_log(side)
    r = read_recording(out)
    assert r.recovered and r.session["session"] == "crash"
    frames = r.frames
    assert len(frames) > 0
    assert frames["index"].tolist() == list(range(len(frames)))  # a gap-free prefix
    assert frames["host_time_ns"].tolist() == [t for _, t in sent[: len(frames)]]
    lost_s = (kill_ns - frames["host_time_ns"].iloc[-1]) / 1e9
    print(f"SIGKILL: {len(frames)}/{len(sent)} frames recovered, last {lost_s:.3f} s lost")
    assert lost_s <= 1.2
    assert r.time_span_ns is not None and r.time_span_ns[1] >= kill_ns - 1.2e9
    assert [f.jpeg for f in r.iter_frames()] == [jpeg_for(i) for i in range(len(frames))]
    assert r.board["seq"].tolist() == list(range(len(r.board)))


@pytest.mark.slow
def test_sigterm_finishes_a_valid_file(tmp_path: Path) -> None:
    proc, out, side = _start_child(tmp_path)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(10) != 0  # RecordingInterrupted propagates after the file is finished
    with open(out, "rb") as f:
        assert make_reader(f).get_summary() is not None
    r = read_recording(out)
    assert not r.recovered
    assert len(r.frames) == len(_side_log(side))  # nothing lost
    assert r.events["code"].tolist()[-1] == "stop" and "SIGTERM" in r.events["text"].iloc[-1]


def test_finish_on_signals_in_process(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    before = signal.getsignal(signal.SIGTERM)
    w = RecordingWriter(path, session="s")
    with pytest.raises(RecordingInterrupted), finish_on_signals(w):
        w.write_event(1, "info", "start")
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1)  # the handler raises before this ends
    assert signal.getsignal(signal.SIGTERM) is before
    r = read_recording(path)
    assert not r.recovered and r.events["code"].tolist() == ["", "stop"]


def test_device_error_still_finishes_the_file(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    with pytest.raises(RuntimeError), RecordingWriter(path, session="s") as w:
        w.write_board([BoardSample(0, 0, 7, 500, 0.0, 0.0)])
        raise RuntimeError("board unplugged")
    r = read_recording(path)
    assert not r.recovered and r.events["level"].tolist() == ["error"]
    assert "board unplugged" in r.events["text"].iloc[0]


def test_bad_input_names_the_file_and_topic(tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match=r"empty\.mcap: empty file"):
        read_recording(empty)
    text = tmp_path / "notes.mcap"
    text.write_text("this is not a recording at all")
    with pytest.raises(RecordingError, match=r"notes\.mcap: not an MCAP file"):
        read_recording(text)
    with pytest.raises(RecordingError, match="no such recording"):
        read_recording(tmp_path / "missing.mcap")
    path = tmp_path / "s.mcap"
    write_session(path, n_frames=1)
    with pytest.raises(RecordingError, match=r"s\.mcap: topic /stage/nothing has no messages"):
        read_recording(path).table("/stage/nothing")
    with pytest.raises(FileExistsError):
        RecordingWriter(path, session="again")
    with RecordingWriter(tmp_path / "b.mcap", session="b") as w:
        with pytest.raises(RecordingError, match="/camera/color: field encoding"):
            w.write_frame(ColorFrame(0, 0, 0, "bgra", b"\x00" * 16, 2, 2))
        with pytest.raises(RecordingError, match="/sim/truth: field t_ns"):
            w.write_truth([{"theta": 1.0}])


def test_session_meta_keeps_the_resolved_hydra_config(tmp_path: Path) -> None:
    from pipeline.config import compose

    cfg = compose(["rig.seed=3"])
    path = tmp_path / "s.mcap"
    with RecordingWriter(path, session="twin-s3") as w:
        w.write_session_meta(5, rig_name="twin", rig_kind="twin", protocol="sweep", config=cfg)
    meta = read_recording(path).session
    assert meta["config"]["rig"]["seed"] == 3 and "hydra" not in meta["config"]
    assert meta["rig_kind"] == "twin" and meta["software_version"]
    assert meta["start_wall_time_iso"].endswith("+00:00") and meta["i0_counts"] is None


def test_a_signal_during_a_write_is_raised_after_it(tmp_path: Path) -> None:
    # The handler must not raise inside mcap's chunk builder: it defers to the end of the write.
    path = tmp_path / "s.mcap"
    w = RecordingWriter(path, session="s")
    with pytest.raises(RecordingInterrupted, match="SIGINT"), finish_on_signals(w):
        w._busy = True  # as if the signal landed inside add_message
        os.kill(os.getpid(), signal.SIGINT)
        w._busy = False
        w.write_event(1, "info", "in flight")  # completes, then raises
        pytest.fail("the deferred signal was not raised")
    r = read_recording(path)
    assert not r.recovered and r.events["text"].tolist()[0] == "in flight"
    assert r.events["code"].tolist() == ["", "stop"]


def test_a_signal_during_a_chunk_flush_waits_for_the_whole_chunk(tmp_path: Path) -> None:
    # The capture loop flushes by age between writes: a Ctrl-C landing inside mcap's flush
    # must not cut the chunk it is writing.
    path = tmp_path / "f.mcap"
    w = RecordingWriter(path, session="f")
    real_flush = w._mcap.flush
    seen: list[bool] = []

    def flush_hit_by_a_signal() -> None:
        os.kill(os.getpid(), signal.SIGINT)  # delivered here, in the middle of the flush
        real_flush()
        seen.append(True)  # reached: the handler did not raise inside the flush

    w._mcap.flush = flush_hit_by_a_signal
    with pytest.raises(RecordingInterrupted, match="SIGINT"), finish_on_signals(w):
        w.write_event(1, "info", "before the flush")
        w.flush()
        pytest.fail("the deferred signal was not raised")
    assert seen == [True]
    r = read_recording(path)
    assert not r.recovered and r.events["text"].tolist()[0] == "before the flush"


def test_truth_fields_holding_vectors_read_back(tmp_path: Path) -> None:
    path = tmp_path / "v.mcap"
    with RecordingWriter(path, session="v") as w:
        w.write_truth([{"t_ns": 1, "tension_n": [1.0, 0.5]}, {"t_ns": 2, "tension_n": [1.1, 0.4]}])
        w.write_truth([{"t_ns": 3, "tension_n": [1.2, 0.3]}])
    truth = read_recording(path).truth
    assert list(truth["t_ns"]) == [1, 2, 3]
    assert [list(v) for v in truth["tension_n"]] == [[1.0, 0.5], [1.1, 0.4], [1.2, 0.3]]


def test_truth_fields_of_ragged_vectors_read_back(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    with RecordingWriter(path, session="r") as w:
        w.write_truth([{"t_ns": 1, "px": [1.0, 2.0]}, {"t_ns": 2, "px": [3.0]}])
    assert [list(v) for v in read_recording(path).truth["px"]] == [[1.0, 2.0], [3.0]]
