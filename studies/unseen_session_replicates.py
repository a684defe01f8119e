"""Is the default data set's unseen-session figure typical? Replicates of it on the twin.

The unseen-session protocol (train on three sessions, test on a fourth) is scored on the
default data set's four sessions: four draws of the session-to-session variation, so its RMSE
and its interval coverage are themselves noisy. This study repeats the whole protocol on
``--groups`` further groups of four twin sessions (seeds 1-4, 5-8, ...; mixed protocol,
processed rows straight from the twin's devices with the camera-label error model of
``pipeline/testing.py``, no rendering) through the real stages: ``pipeline.train``
(fibercal's default model, leave-one-session-out, correction weight and session shift from the
other folds) and ``pipeline.evaluate`` (the thesis recipe, linear least squares and the kinematics
inverse on the same folds). Every session starts with the calibration routine, and the
held-out sessions are also scored after it, uncalibrated and calibrated with camera labels and
without (the evaluation's "new session" figures). Per group and pooled over all groups it
prints the total-angle RMSE of fibercal and the thesis recipe against truth and labels, their
ratio (target <= 0.5), the 95 % coverage of every target (target 0.90-0.98), and every angle's
pooled RMSE by method.

    python studies/unseen_session_replicates.py --groups 6
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

from pipeline import evaluate, train
from pipeline.config import compose

ROOT = Path(__file__).resolve().parents[1]

TARGETS = ("theta_total_deg", "theta_dip_deg", "theta_pip_deg", "theta_mcp_deg", "force_n")


def _write_session(processed: Path, seed: int) -> None:
    from pipeline.testing import write_twin_sessions

    # Each session starts with the calibration routine, as make all's do.
    write_twin_sessions(processed, seeds=[seed], overrides=["protocol.calibrate=true"])


def run_group(root: Path, seeds: list[int]) -> dict:
    """Train and evaluate one group of sessions leave-one-session-out; the evaluation metrics."""
    processed = root / "processed"
    Parallel(n_jobs=2)(delayed(_write_session)(processed, s) for s in seeds)
    cfg = compose([
        f"paths.processed={processed}", f"paths.outputs={root / 'outputs'}",
        f"paths.reports={root / 'reports'}", f"paths.models={root / 'models'}",
        "split=loso", "run=replicate", "train.progress=false",
        "evaluate.baselines=[thesis,linear,kinematics]", "evaluate.thesis_protocols=false",
        "evaluate.plots=false", "evaluate.cache=false",
    ])  # fmt: skip
    train.run(cfg)
    evaluate.run(cfg)
    return json.loads((root / "reports" / "replicate" / "metrics.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--groups", type=int, default=6)
    ap.add_argument(
        "--workdir", type=Path, default=None,
        help="keep every group's sessions, runs and reports here (default: a temporary folder)",
    )  # fmt: skip
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="fibercal-replicates-") as tmp:
        work = args.workdir or Path(tmp)
        for g in range(args.groups):
            seeds = list(range(4 * g + 1, 4 * g + 5))
            m = run_group(work / f"group{g}", seeds)
            rows.append((seeds, m))
            _print_group(seeds, m)
    _print_summary(rows)


def _loso(m: dict, method: str, target: str, against: str) -> dict:
    return m["methods"][method][target]["loso"][against]


def _short(target: str) -> str:
    return target.removeprefix("theta_").removesuffix("_deg")


def _print_group(seeds: list[int], m: dict) -> None:
    t = "theta_total_deg"
    fib, thesis = (_loso(m, k, t, "truth")["rmse"] for k in ("model", "thesis"))
    cover = "  ".join(
        f"{_short(k)} {_loso(m, 'model', k, 'truth')['coverage_95']:.2f}" for k in TARGETS
    )
    print(
        f"sessions {seeds[0]}-{seeds[-1]}: total vs truth fibercal {fib:.2f} thesis {thesis:.2f} "
        f"ratio {fib / thesis:.2f} | 95 % cover {cover}",
        flush=True,
    )


def _row_weighted(rows: list[tuple[list[int], dict]], method: str, target: str, against: str,
                  value: Callable[[dict], float]) -> float:  # fmt: skip
    """``value`` of each group's metrics, averaged over the groups weighted by their rows."""
    recs = [_loso(m, method, target, against) for _, m in rows]
    n = np.array([r["n"] for r in recs], dtype=float)
    return float(np.sum(n * np.array([value(r) for r in recs])) / n.sum())


def _pooled_rmse(
    rows: list[tuple[list[int], dict]], method: str, target: str, against: str
) -> float:
    """RMSE over every group's rows, from the groups' mean squared errors."""
    return float(np.sqrt(_row_weighted(rows, method, target, against, lambda r: r["rmse"] ** 2)))


def _print_summary(rows: list[tuple[list[int], dict]]) -> None:
    t = "theta_total_deg"
    for against in ("truth", "labels"):
        ratios = [
            _loso(m, "model", t, against)["rmse"] / _loso(m, "thesis", t, against)["rmse"]
            for _, m in rows
        ]
        fib, thesis = (_pooled_rmse(rows, k, t, against) for k in ("model", "thesis"))
        print(
            f"pooled vs {against}: fibercal {fib:.2f} thesis {thesis:.2f} "
            f"ratio {fib / thesis:.2f}; "
            f"per group ratio median {np.median(ratios):.2f}, "
            f"range {min(ratios):.2f}-{max(ratios):.2f}"
        )
    for k in TARGETS[:-1]:
        by_method = {
            a: _pooled_rmse(rows, a, k, "truth") for a in ("model", "linear", "kinematics")
        }
        print(
            f"{k} RMSE vs truth, pooled: " + "  ".join(f"{a} {v:.2f}" for a, v in by_method.items())
        )
    for k in TARGETS:
        pooled = _row_weighted(rows, "model", k, "truth", lambda r: r["coverage_95"])
        c = [_loso(m, "model", k, "truth")["coverage_95"] for _, m in rows]
        print(
            f"95 % coverage vs truth {k}: pooled {pooled:.3f}, per group {min(c):.2f}-{max(c):.2f}"
        )
    _print_new_session(rows)


def _print_new_session(rows: list[tuple[list[int], dict]]) -> None:
    """The held-out sessions after their routine, in the three modes, pooled over the groups."""
    print("new session (rows after the routine), RMSE vs truth / 95 % coverage, pooled:")
    for k in TARGETS:
        cells = []
        for mode in ("uncalibrated", "camera", "none"):
            by_group = [m.get("new_session", {}).get(k, {}).get(mode, {}) for _, m in rows]
            figs = [f for g in by_group for f in g.get("sessions", {}).values()]
            if not figs:
                cells.append(f"{mode} -")
                continue
            n = np.array([f["n"] for f in figs], float)
            rmse = np.sqrt(np.sum(n * np.square([f["rmse_truth"] for f in figs])) / n.sum())
            cover = np.sum(n * np.array([f["coverage"] for f in figs])) / n.sum()
            cells.append(f"{mode} {rmse:.2f} / {cover:.3f}")
        print(f"  {k}: " + "  ".join(cells))


if __name__ == "__main__":
    main()
