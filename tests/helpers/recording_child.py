"""A capture-like process for the crash tests: writes frames and board samples in real time.

Usage: ``python recording_child.py OUT.mcap SIDE.log [FPS]``. After each frame is handed to the
writer, its host time goes to the side log (line-buffered), so the parent knows what was sent.
"""

from __future__ import annotations

import sys
import time

import cv2
import numpy as np


def jpeg_for(index: int) -> bytes:
    """A small deterministic JPEG (160x120) that differs per frame."""
    img = np.full((120, 160, 3), index % 256, dtype=np.uint8)
    cv2.putText(img, str(index), (10, 60), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (255, 255, 255), 2)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    return buf.tobytes()


def main(out: str, side: str, fps: float = 50.0, duration_s: float = 30.0) -> None:
    from pipeline.recording import RecordingWriter, finish_on_signals
    from rig.interfaces import BoardSample, ColorFrame

    period_ns = int(1e9 / fps)
    with (
        open(side, "w", buffering=1) as log,
        RecordingWriter(out, session="crash", flush_interval_s=0.5) as writer,
        finish_on_signals(writer),
    ):
        writer.write_session_meta(time.monotonic_ns(), rig_name="t", rig_kind="twin", protocol="x")
        log.write("ready\n")
        t0 = time.monotonic_ns()
        seq = 0
        for i in range(int(duration_s * fps)):
            t_next = t0 + i * period_ns
            time.sleep(max(0.0, (t_next - time.monotonic_ns()) / 1e9))
            now = time.monotonic_ns()
            samples = [
                BoardSample(seq + k, (now // 1000) + k, now + k, 512, 0.0, 0.1) for k in range(4)
            ]
            seq += 4
            writer.write_board(samples)
            writer.write_frame(ColorFrame(i, now // 1000, now, "jpeg", jpeg_for(i), 160, 120))
            log.write(f"{i} {now}\n")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], *(float(a) for a in sys.argv[3:]))
