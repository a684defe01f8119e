"""Fault-matrix cells of a whole capture: Kinect frames dropped or late on the twin, serial
garbage on the board's line and Dynamixel status packets timing out or corrupt on the
emulated peers (``rig=hardware`` over pseudo-terminals, the real pyserial and dynamixel-sdk).

Each cell: what survives, what the user is told, and that nothing earlier is lost.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline import align, capture, extract
from pipeline.config import compose
from pipeline.recording import read_recording
from rig.hardware.board import format_line
from tests.rig.hardware.dxl_peer import DxlPeer
from tests.rig.hardware.line_peers import PtyPeer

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
