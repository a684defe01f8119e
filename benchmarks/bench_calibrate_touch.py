"""Benchmark: calibration by touch on one core, against the camera's update on the same rows.

On the newest artifact of every target under ``models/`` (``make all``) and a touch routine (a
fresh twin session's when ``--session-file`` is missing), one thread, alternating rounds: the
touch update in memory (contacts, the joint update through the kinematics, every target
adapted: ``pipeline.calibrate.touch``) against the named baseline, ``labels=camera`` in memory
(``rig.estimator.session_calibration.fit_session``). See docs/session_calibration.md ("Time").

    python benchmarks/bench_calibrate_touch.py [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pandas as pd

from pipeline.calibrate import base_versions, estimate_rows
from pipeline.calibrate.touch import touch_data, touch_routine_rows
from pipeline.config import compose, validate_config
from rig.estimator import LiveEstimator
from rig.estimator.session_calibration import fit_session, known_values
from rig.touch_calibration import JOINT_TARGETS, TOTAL_TARGET, fit_touch

ANGLES = (*JOINT_TARGETS, TOTAL_TARGET)


def touch_in_memory(ests: dict[str, LiveEstimator], rows: pd.DataFrame, rig) -> None:
    angle = {t: e for t, e in ests.items() if t in ANGLES}
    data = touch_data(rows, angle, rig.stage.touch, "bench")
    post = fit_touch(
        data, {t: e.session_prior for t, e in angle.items()}, rig.finger, rig.stage.touch
    )
    for t, e in ests.items():
        if t in post.fits:
            e.adapt(post.fits[t])
        else:
            value = np.asarray(estimate_rows(e, rows).value, np.float64)
            known = known_values(t, rows["phase"].to_numpy(), "none")
            e.adapt(fit_session(value, known, e.session_prior, "none"))


def camera_in_memory(ests: dict[str, LiveEstimator], rows: pd.DataFrame) -> None:
    direction = rows["direction"].to_numpy(np.float64)
    ok = rows["label_ok"].to_numpy(bool)
    for t, e in ests.items():
        value = np.asarray(estimate_rows(e, rows).value, np.float64)
        known = np.where(ok, rows[t].to_numpy(np.float64), np.nan)
        e.adapt(fit_session(value, known, e.session_prior, "camera", direction))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=Path("models"))
    ap.add_argument("--session-file", type=Path, default=Path("data/bench/touch-s301.parquet"))
    ap.add_argument("--seed", type=int, default=301)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    if not args.models.is_dir():
        raise SystemExit(f"bench_calibrate_touch: needs {args.models}/ (run `make all`)")
    if not args.session_file.is_file():
        from pipeline.dataset import write_processed
        from pipeline.dataset.twin import twin_session

        over = ["protocol.calibrate=true", "protocol.touch=true", "protocol.phases.1.cycles=1"]
        args.session_file.parent.mkdir(parents=True, exist_ok=True)
        write_processed(twin_session(args.seed, "sweep", "bench", over), args.session_file)
    rig = validate_config(compose([])).rig
    rows = touch_routine_rows(pd.read_parquet(args.session_file), "bench")
    bases = base_versions(args.models)
    print(f"touch routine: {len(rows)} rows; targets: {', '.join(bases)}")
    times: dict[str, list[float]] = {"touch": [], "camera": []}
    for _ in range(args.rounds):
        ests = {t: LiveEstimator.load(p) for t, p in bases.items()}
        t0 = time.thread_time()
        touch_in_memory(ests, rows, rig)
        times["touch"].append(time.thread_time() - t0)
        ests = {t: LiveEstimator.load(p) for t, p in bases.items()}
        t0 = time.thread_time()
        camera_in_memory(ests, rows)
        times["camera"].append(time.thread_time() - t0)
    tc, cc = np.median(times["touch"]), np.median(times["camera"])
    print(f"touch (in memory, all targets): {tc * 1e3:8.1f} ms CPU (median of {args.rounds})")
    print(f"camera (baseline, same rows):   {cc * 1e3:8.1f} ms CPU")
    print(f"ratio touch / camera: {tc / cc:.2f}x")


if __name__ == "__main__":
    main()
