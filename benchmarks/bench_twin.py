"""Digital-twin speed: simulated seconds per wall second, as a ratio to real time (baseline 1x).

A session driven as capture drives it (50 Hz control loop, 200 Hz board, 30 fps JPEG camera,
the truth), on one core, for two motions: ``sweep`` (the thesis's chapter V protocol, the
default session) and ``ramp`` (a continuous slow ramp, every frame new: the worst case), each
with and without the camera. Target: >= 10x real time with the camera. See docs/results.md
("The twin's speed"). Run: ``python benchmarks/bench_twin.py`` (or ``make bench``); it prints,
it asserts nothing.
"""

from __future__ import annotations

import os

# Run in place as well as installed (``make bench`` uses the editable install).
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import time  # noqa: E402 (after the thread settings)

import numpy as np  # noqa: E402

from rig.config import load_rig_config  # noqa: E402
from rig.twin import make_twin_rig, run_sweep  # noqa: E402

CONTROL_HZ = 50.0


def _sweep_totals() -> tuple[np.ndarray, float]:
    """Commanded totals of the sweep protocol (one per dwell) and the dwell, s."""
    step, dwell = 5.0, 0.5
    up = np.arange(0.0, 120.0 + step / 2, step)
    cycle = np.r_[up, up[::-1][1:]]
    rest = np.zeros(round(3.0 / dwell))
    return np.r_[rest, cycle, cycle[1:]], dwell


def _ramp_totals() -> tuple[np.ndarray, float]:
    """A continuous 0 -> 120 -> 0 deg ramp over 40 s, one command per control tick."""
    n = round(20.0 * CONTROL_HZ)
    up = np.linspace(0.0, 120.0, n)
    return np.r_[up, up[::-1]], 1.0 / CONTROL_HZ


def _time(totals: np.ndarray, dwell_s: float, camera: bool) -> tuple[float, float, dict]:
    rig = make_twin_rig(load_rig_config("twin"))
    t0 = time.perf_counter()
    if camera:
        rig.start()
    else:
        for device in (rig.board, rig.stage, rig.motors):
            device.start()
    sim0 = rig.clock.now_ns()
    res = run_sweep(rig, totals, dwell_s, CONTROL_HZ, read_camera=camera, start=False)
    wall = time.perf_counter() - t0
    sim_s = (rig.clock.now_ns() - sim0) * 1e-9
    rig.stop()
    stats = dict(rig.camera.stats) if camera else {}
    stats.update(frames=len(res.frames), board=len(res.board))
    return sim_s, wall, stats


def main() -> None:
    import cv2

    cv2.setNumThreads(1)
    print("twin speed: simulated s per wall s (baseline: real time = 1.0x); one core")
    for name, (totals, dwell) in (("sweep", _sweep_totals()), ("ramp", _ramp_totals())):
        for camera in (True, False):
            sim_s, wall, stats = _time(totals, dwell, camera)
            label = "with camera" if camera else "no camera  "
            print(
                f"  {name:5s} {label}: {sim_s:6.1f} sim s in {wall:6.2f} wall s = "
                f"{sim_s / wall:6.1f}x real time  {stats}"
            )


if __name__ == "__main__":
    main()
