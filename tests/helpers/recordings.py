"""A small recording touching every topic, for the reader's and its users' tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.recording import RecordingWriter
from rig.interfaces import (
    BoardSample,
    CameraCalibration,
    ColorFrame,
    MotorCommand,
    MotorState,
    StageState,
)
from tests.helpers.recording_child import jpeg_for

CAL = CameraCalibration(1280, 720, (605.0, 0.0, 640.0, 0.0, 605.0, 360.0, 0.0, 0.0, 1.0))
MS = 1_000_000


def write_session(path: Path, n_frames: int = 20, **kwargs) -> list[bytes]:
    """A small session touching every topic; returns the JPEGs written."""
    jpegs = [jpeg_for(i) for i in range(n_frames)]
    with RecordingWriter(path, session="s1", **kwargs) as w:
        w.write_session_meta(0, rig_name="twin", rig_kind="twin", protocol="sweep", config={"a": 1})
        w.write_calibration(CAL)
        w.write_phase(0, 0, "rest", name="rest", target={"duration_s": 3.0})
        for i, jpeg in enumerate(jpegs):
            t = (i + 1) * 33 * MS
            w.write_board(
                [
                    BoardSample(
                        6 * i + k, 5000 * (6 * i + k), t + k * 5 * MS, 500 + k, 0.1 * k, -0.2
                    )
                    for k in range(6)
                ]
            )
            w.write_frame(ColorFrame(i, 1000 + 33_000 * i, t, "jpeg", jpeg, 160, 120))
            w.write_motor_state(MotorState(i, t, 100 + i, 200 - i, 5, -5))
            w.write_motor_command(MotorCommand(t, 110 + i, 190 - i, clamped=i == 3))
            w.write_stage(StageState(i, t, 0.1 * i, 1.0, "soft"))
            w.write_truth([{"t_ns": t, "theta_dip_deg": float(i), "force_n": np.float64(0.5)}])
        w.write_event(10 * MS, "info", "I0 measured", code="i0", data={"i0_counts": 812.5})
        w.write_phase(20 * MS, 1, "sweep", target={"total_deg": [0.0, 120.0]})
    return jpegs
