"""``make capture`` with ``rig=hardware``: the board is the firmware in simavr on a pty, the
camera, motors and stage come from the twin (``hardware.twin_devices``)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from pipeline import capture
from pipeline.config import compose
from pipeline.recording import read_recording
from tests.helpers.board_emulator import BoardEmulator, twin_voltage_trace, write_trace

pytestmark = pytest.mark.usefixtures("firmware")

#: About 3 s of protocol: 1 s of rest, then 0 -> 60 -> 0 deg in one 60 deg step.
SHORT = [
    "protocol.phases.0.duration_s=1",
    "protocol.phases.1.cycles=1",
    "protocol.phases.1.step_deg=60",
    "protocol.phases.1.total_deg=[0,60]",
    "protocol.phases.1.dwell_s=0.3",
    "capture.progress=false",
]


def _compose(tmp_path: Path, port: str, session: str, *extra: str):
    return compose(
        [
            "rig=hardware",
            f"rig.hardware.board_port={port}",
            "rig.hardware.board_start_timeout_s=20",
            "rig.hardware.twin_devices=[camera,motors,stage]",
            f"paths.raw={tmp_path}",
            f"session={session}",
            *SHORT,
            *extra,
        ]
    )


def test_capture_records_the_emulated_board(tmp_path: Path) -> None:
    volts = write_trace(tmp_path / "adc.txt", twin_voltage_trace(duration_s=6.0), "{:.6f} {:.6f}")
    with BoardEmulator(tmp_path, adc_trace=volts, realtime=True) as emu:
        summary = capture.run(_compose(tmp_path, emu.port, "emulated"))
    assert summary["stopped_by"] == "completed" and summary["rig"] == "hardware"
    rec = read_recording(summary["path"])
    assert rec.board.shape[0] == summary["board_samples"] > 0
    assert summary["board"]["corrupt"] == summary["board"]["missing"] == 0
    # Every line the host received is in the file, in order, with the tendon cell's column.
    assert list(rec.board["seq"]) == list(range(rec.board.shape[0]))
    assert rec.board["tendon_force_n"].notna().all()
    assert rec.frames.shape[0] > 0 and rec.motor_state.shape[0] > 0  # the twin's devices


def test_pty_closing_mid_capture_keeps_what_was_recorded(tmp_path: Path) -> None:
    # The board "unplugs" (the harness exits, closing the pty) once it has sent 100 samples;
    # the protocol's 60 s rest cannot have ended by then, however fast the emulator runs.
    with BoardEmulator(tmp_path, realtime=True) as emu:

        def unplug_after_100_samples() -> None:
            while emu.proc is not None and emu.proc.poll() is None:
                ev = emu.events()
                if ev.resets and sum(c > ev.resets[-1][0] for c in ev.line_cycles) > 100:
                    emu.close()
                    return
                time.sleep(0.05)

        closer = threading.Thread(target=unplug_after_100_samples, daemon=True)
        closer.start()
        # A device error ends the capture early: it is kept as .partial, never renamed.
        with pytest.raises(capture.CaptureIncomplete) as stopped:
            capture.run(
                _compose(tmp_path, emu.port, "unplugged", "protocol.phases.0.duration_s=60")
            )
        closer.join(timeout=10)
    summary = stopped.value.summary
    assert stopped.value.exit_code == 1
    assert summary["stopped_by"].startswith("device error: sensor board")
    assert str(summary["path"]).endswith(".mcap.partial")
    rec = read_recording(summary["path"])  # finished and readable, with what was recorded
    assert 0 < rec.board.shape[0] == summary["board_samples"]
    assert list(rec.board["seq"]) == list(range(rec.board.shape[0]))
    assert any("sensor board" in text for text in rec.events["text"])
