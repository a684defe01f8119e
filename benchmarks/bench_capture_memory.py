"""Memory of a long twin capture: peak RSS at every 5 simulated minutes of a session of at least
30 minutes.

``pipeline.capture.run`` records a ``protocol=random`` session with 30 minutes of postures (the
moves between them make it longer) on the twin (faster than real time; the camera at 320x240 to
keep the run short) into a temporary folder. At each 5-minute mark of the session the process's
peak RSS so far (``VmHWM``) is read. Baseline: the peak at the first mark (5 min), measured in
the same run; the figure is the ratio of the last mark's peak to it (1.00: memory held flat).
``FIBERCAL_BENCH_MINUTES`` shortens the session. Run with ``python
benchmarks/bench_capture_memory.py`` (or ``make bench``); it prints, it asserts nothing.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from pipeline import capture
from pipeline.config import compose

MINUTES = int(os.environ.get("FIBERCAL_BENCH_MINUTES", "30"))
MARK_S = 300.0 if MINUTES >= 10 else 60.0
DWELL_S = 0.8  # configs/protocol/random.yaml


def _peak_rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def main() -> None:
    marks: list[tuple[float, float]] = []
    drain = capture._drain

    def measured_drain(rig, writer, stats):  # type: ignore[no-untyped-def]
        out = drain(rig, writer, stats)
        t_s = stats.recorded_s
        due = (len(marks) + 1) * MARK_S
        if t_s >= due:  # every mark to the end of the session
            marks.append((t_s, _peak_rss_mb()))
        return out

    capture._drain = measured_drain
    n_postures = round(MINUTES * 60.0 / DWELL_S)  # the moves between postures add to this
    with tempfile.TemporaryDirectory(prefix="fibercal-bench-mem-") as tmp:
        cfg = compose(
            [
                "protocol=random",
                f"protocol.phases.1.n_postures={n_postures}",
                "rig.camera.width=320",
                "rig.camera.height=240",
                "rig.twin.camera.base_px=[210.0,125.0]",
                "rig.camera.cx=160.0",
                "rig.camera.cy=120.0",
                f"paths.raw={tmp}",
                "session=long",
                "capture.progress=false",
            ]
        )
        wall0 = time.perf_counter()
        summary = capture.run(cfg)
        wall = time.perf_counter() - wall0
    capture._drain = drain
    print(
        f"twin capture of {summary['duration_s'] / 60:.1f} simulated min in {wall:.0f} s wall "
        f"({summary['frames']} frames, {summary['file_mb']} MB)"
    )
    if not marks:
        print("no mark reached")
        return
    base = marks[0][1]
    print(f"baseline: peak RSS at the first mark ({marks[0][0] / 60:.0f} min) = {base:.0f} MB")
    for t_s, mb in marks:
        print(f"  {t_s / 60:5.1f} min  peak RSS {mb:7.1f} MB  ratio {mb / base:.3f}")
    print(f"last/first: {marks[-1][1] / base:.3f} (1.00 = flat)")


if __name__ == "__main__":
    main()
