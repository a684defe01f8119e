"""Benchmark: the session calibration's compute on one core, against refitting a network.

On the newest artifact of every target under ``models/`` (``make all``) and a default session's
routine, one thread, alternating rounds: the deployed estimates and the Bayesian update
(``rig.estimator.session_calibration.fit_session``), against the named baseline, a trainbr network
of the shipped size refitted on the same routine rows for every target. See
docs/session_calibration.md ("The update").

    python benchmarks/bench_calibrate.py [--session twin-s1] [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pandas as pd
import torch

from pipeline.calibrate import base_versions, estimate_rows, routine_rows
from pipeline.train.brnn import BayesianRegularizedMLP
from rig.estimator import LiveEstimator
from rig.estimator.session_calibration import fit_session, known_values


def calibrate_in_memory(estimators: dict[str, LiveEstimator], rows: pd.DataFrame) -> None:
    direction = rows["direction"].to_numpy(np.float64)
    for target, est in estimators.items():
        value = np.asarray(estimate_rows(est, rows).value, np.float64)
        camera = rows[target].to_numpy(np.float64)
        known = known_values(target, rows["phase"].to_numpy(), "camera", camera)
        est.adapt(fit_session(value, known, est.session_prior, "camera", direction))


def refit(estimators: dict[str, LiveEstimator], rows: pd.DataFrame) -> None:
    for target, est in estimators.items():
        ok = rows["label_ok"].to_numpy(bool)
        x = rows.loc[ok, list(est.inputs)].to_numpy(np.float64)
        y = rows.loc[ok, target].to_numpy(np.float64)
        hidden = int(est.artifact.meta["network"]["hidden_units"])
        net = BayesianRegularizedMLP(hidden_units=hidden, n_restarts=1, epochs=120, n_threads=1)
        net.fit(x, y)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", default="twin-s1")
    ap.add_argument("--processed", type=Path, default=Path("data/processed"))
    ap.add_argument("--models", type=Path, default=Path("models"))
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    path = args.processed / f"{args.session}.parquet"
    if not path.is_file() or not args.models.is_dir():
        raise SystemExit(f"bench_calibrate: needs {path} and {args.models}/ (run `make all`)")
    rows = routine_rows(pd.read_parquet(path), args.session)
    bases = base_versions(args.models)
    print(f"routine of {args.session}: {len(rows)} rows; targets: {', '.join(bases)}")
    times: dict[str, list[float]] = {"calibrate": [], "refit": []}
    for _ in range(args.rounds):
        ests = {t: LiveEstimator.load(p) for t, p in bases.items()}
        t0 = time.thread_time()
        calibrate_in_memory(ests, rows)
        times["calibrate"].append(time.thread_time() - t0)
        t0 = time.thread_time()
        refit(ests, rows)
        times["refit"].append(time.thread_time() - t0)
    cal, ref = np.median(times["calibrate"]), np.median(times["refit"])
    print(f"calibrate (in memory, all targets): {cal * 1e3:8.1f} ms CPU (median of {args.rounds})")
    print(f"refit (baseline, trainbr per target): {ref * 1e3:8.1f} ms CPU")
    print(f"ratio refit / calibrate: {ref / cal:.0f}x")


if __name__ == "__main__":
    main()
