"""Fault-matrix cells of a whole capture: Kinect frames dropped or late on the twin, serial
garbage on the board's line and Dynamixel status packets timing out or corrupt on the
emulated peers (``rig=hardware`` over pseudo-terminals, the real pyserial and dynamixel-sdk).

Each cell: what survives, what the user is told, and that nothing earlier is lost.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline import align, capture, extract
from pipeline.config import compose
from pipeline.recording import read_recording
from tests.helpers.dxl_peer import INST_SYNC_WRITE, DxlPeer, wait_until
from tests.helpers.hardware_rig import PTY_MOTOR_LATENCY_MS
from tests.helpers.line_peers import PEER_STALL_TIMEOUT_S, GarbageBoard

#: About 6 simulated seconds: a rest, then 0 -> 80 -> 0 in 40 deg steps.
SHORT = [
    "protocol.phases.0.duration_s=1.5",
    "protocol.phases.1.cycles=1",
    "protocol.phases.1.step_deg=40",
    "protocol.phases.1.total_deg=[0,80]",
    "protocol.phases.1.dwell_s=0.3",
    "protocol.phases.1.move_s=0.6",
    "capture.progress=false",
    "extract.progress=false",
    "align.plot=false",
]


def _paths(root: Path) -> list[str]:
    return [f"paths.{k}={root / k}" for k in ("raw", "interim", "processed")]


# -- Kinect frames dropped or late (the twin camera's fault model) -------------------------------
def test_dropped_and_late_frames_are_neither_invented_nor_mislabelled(tmp_path: Path) -> None:
    faults = [
        "rig.seed=4",
        "rig.twin.camera.drop_probability=0.1",
        "rig.twin.camera.late_probability=0.15",
        "rig.twin.camera.late_ms=[40,120]",
    ]
    cfg = compose([*_paths(tmp_path), "session=cam", *SHORT, *faults])
    cap = capture.run(cfg)
    rec = read_recording(cap["path"])
    truth = rec.truth[rec.truth["source"] == "frame"].drop_duplicates("frame_index")
    events = truth["events"].tolist()
    dropped = {
        int(i) for i, e in zip(truth["frame_index"], events, strict=True) if e.get("dropped")
    }
    late = {int(i) for i, e in zip(truth["frame_index"], events, strict=True) if "late_ms" in e}
    assert len(dropped) > 10 and len(late) > 10  # the seeded draws did happen
    # What survives: every frame not dropped, in order, with its own device timestamp.
    recorded = rec.frames["index"].to_numpy(np.int64)
    delivered = set(truth["frame_index"].astype(int)) - dropped
    assert set(recorded) <= delivered
    # Only frames still in flight when the capture stopped are missing besides the dropped.
    assert min(delivered - set(recorded), default=recorded[-1] + 1) > recorded[-1]
    assert np.all(np.diff(recorded) > 0) and np.all(np.diff(rec.frames["host_time_ns"]) >= 0)
    assert cap["frames"] == len(recorded)

    extract.run(cfg)
    report = align.run(cfg)["sessions"]["cam"]
    rows = pd.read_parquet(tmp_path / "processed" / "cam.parquet")
    # Dropped frames are not invented; late ones are sampled at their real exposure.
    assert set(rows["frame"]) <= set(recorded) and not set(rows["frame"]) & dropped
    timing = report["truth_timing_error"]["frame_exposure"]
    assert timing["n"] == len(recorded) and timing["max_ms"] < 1.0
    ok = rows[rows["label_ok"]]
    err = np.abs(ok["theta_total_deg"] - ok["true_theta_total_deg"])
    assert np.median(err) <= 0.3 and np.percentile(err, 95) <= 1.0
    late_rows = ok[ok["frame"].isin(late)]
    assert len(late_rows) > 5
    late_err = np.abs(late_rows["theta_total_deg"] - late_rows["true_theta_total_deg"])
    assert late_err.max() <= 1.5  # a late frame carries its own exposure's angles


# -- serial garbage on the board's line during a whole capture ----------------------------------


@pytest.mark.parametrize("fraction", [0.01, 0.10])
def test_serial_garbage_during_a_capture(tmp_path: Path, fraction: float) -> None:
    with GarbageBoard(fraction, seed=int(fraction * 100)) as board:
        cfg = compose([
            "rig=hardware", f"rig.hardware.board_port={board.port}",
            "rig.hardware.twin_devices=[camera,motors,stage]", f"paths.raw={tmp_path}",
            "session=g", *SHORT[:6], "protocol.phases.0.duration_s=0.5",
            "protocol.phases.1.total_deg=[0,40]", "capture.progress=false",
        ])  # fmt: skip
        summary = capture.run(cfg)
    assert summary["stopped_by"] == "completed"  # the capture completes
    rec = read_recording(summary["path"])  # and the recording reads
    stats = summary["board"]
    share = board.garbage_bytes / (board.garbage_bytes + board.good_bytes)
    assert share == pytest.approx(fraction, rel=0.3)
    # Good samples kept, exactly as sent; garbage counted, never taken for a sample.
    # Including what the reader received after the loop's last read, before the rig stopped.
    assert rec.board.shape[0] == summary["board_samples"] == stats["received"] > 0
    for seq, counts in zip(rec.board["seq"], rec.board["photodiode_counts"], strict=True):
        assert f",{counts}," in board.sent[int(seq)].decode()
    assert np.all(np.diff(rec.board["seq"].to_numpy()) > 0)
    lost = stats["missing"]
    assert stats["corrupt"] + stats["discarded_bytes"] > 0 and lost > 0
    assert stats["received"] >= (0.9 if fraction < 0.05 else 0.4) * (stats["received"] + lost)


# -- Dynamixel status packets timing out or with a bad CRC during a whole capture ----------------
def _dxl_capture(board: GarbageBoard, peer: DxlPeer, root: Path, *extra: str) -> dict:
    cfg = compose([
        "rig=hardware", f"rig.hardware.board_port={board.port}",
        f"rig.hardware.motor_port={peer.port}", "rig.hardware.twin_devices=[camera,stage]",
        f"rig.hardware.motor_latency_ms={PTY_MOTOR_LATENCY_MS}",
        # The board's peer is a thread of this process, so under load it shares the GIL with
        # dynamixel-sdk's polling reads and its stream can pause: these cells test the motor
        # bus, so the stall watchdog (tested on its own in tests/rig/hardware) stays out of it.
        f"rig.hardware.stall_timeout_s={PEER_STALL_TIMEOUT_S}",
        f"paths.raw={root}", "session=d", *SHORT[:6], "protocol.phases.0.duration_s=0.5",
        "protocol.phases.1.total_deg=[0,40]", "capture.progress=false", *extra,
    ])  # fmt: skip
    return capture.run(cfg)


def test_dynamixel_faults_during_a_capture_are_retried(tmp_path: Path) -> None:
    # Seeded faults, never two transactions in a row: one retry absorbs each. A second retry
    # keeps a reply that a loaded machine delivers late after a fault from ending the capture.
    with GarbageBoard(0.0, seed=3) as board, DxlPeer(start_position=2048, seed=5) as peer:
        peer.fault_rates = {"crc": 0.04, "timeout": 0.04}
        summary = _dxl_capture(board, peer, tmp_path, "rig.hardware.motor_retries=2")
    assert summary["stopped_by"] == "completed" and summary["complete"]
    assert min(peer.faults.values()) >= 3  # the draws did happen
    # Every fault cost a retry (a reply late on a loaded machine may cost one more), and the
    # user is told how many there were.
    assert summary["motors"]["retries"] >= peer.faults["crc"] + peer.faults["timeout"]
    assert f"motor retries {summary['motors']['retries']}" in capture.format_summary(summary)
    rec = read_recording(summary["path"])
    assert not rec.recovered and rec.truncation is None
    # No tick lost its motor state to a fault: one per tick, in order.
    assert rec.motor_state.shape[0] == summary["motor_states"] > 200
    assert np.all(np.diff(rec.motor_state["host_time_ns"].to_numpy()) > 0)


def test_a_motor_bus_gone_silent_mid_capture_keeps_what_was_recorded(tmp_path: Path) -> None:
    (tmp_path / "d.mcap").write_bytes(b"precious")
    with GarbageBoard(0.0, seed=3) as board, DxlPeer(start_position=2048) as peer:

        def unplug_after_100_ticks() -> None:  # one goal sync write per tick, never retried
            wait_until(lambda: len(peer.instructions(INST_SYNC_WRITE)) >= 100, timeout_s=60.0)
            peer.answering = False

        threading.Thread(target=unplug_after_100_ticks, daemon=True).start()
        # Retries as in the test above: on a loaded machine a reply the peer sends late must
        # not end the capture before the bus goes silent; a silent bus fails every attempt.
        with pytest.raises(capture.CaptureIncomplete, match="stopped early") as info:
            _dxl_capture(board, peer, tmp_path, "overwrite=true", "rig.hardware.motor_retries=2")
    summary = info.value.summary
    assert info.value.exit_code == 1
    assert summary["stopped_by"].startswith(f"device error: motor 1 (flexor) on {peer.port}")
    assert (tmp_path / "d.mcap").read_bytes() == b"precious"  # the old recording is untouched
    rec = read_recording(tmp_path / "d.mcap.partial")
    assert not rec.recovered  # finished cleanly, and called truncated
    assert rec.truncation is not None and "stopped early (device error" in rec.truncation
    assert rec.motor_state.shape[0] == summary["motor_states"] >= 90
    assert 1.0 < summary["duration_s"] < summary["protocol_duration_s"] - 1.0
