"""How far the session update should trust the routine: its noise per bin scaled down.

The update weighs each routine bin by ``bin_noise_sd`` (what the routine cannot show), scaled
by what the training sessions chose (``noise_scale``). The shipped models calibrated on fresh
twin mountings (seeds 401-404, one per protocol) with the measured noise scaled by 1, 0.5, 0.25
and 0.1: RMSE and coverage after the routine against the truth, beside the scale the training
run's own sessions choose. Writes ``reports/routine_trust/``. See docs/session_calibration.md.

    python studies/routine_trust.py [--scales 1 0.5 0.25 0.1]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.calibrate import estimate_rows
from pipeline.dataset.twin import twin_session
from pipeline.evaluate.metrics import Z95
from pipeline.files import write_study
from pipeline.train.session_shift import (
    after_routine_mse,
    session_calibration_priors,
    shrunk,
)
from rig.estimator import load_all
from rig.estimator.session_calibration import ROUTINE_PHASES, fit_session

ROOT = Path(__file__).resolve().parents[1]
PROTOCOLS = ("sweep", "random", "press", "mixed")
TARGETS = ("theta_total_deg", "theta_dip_deg", "theta_pip_deg", "theta_mcp_deg")
GOAL_DEG = 0.5
COVERAGE_BAND = (0.90, 0.98)


def session_sums(models: Path, protocol: str, seed: int, scales: list[float]) -> dict[str, Any]:
    """Squared errors, rows and rows inside the 95 % interval per scale and target."""
    df = twin_session(seed=seed, protocol=protocol, overrides=["protocol.calibrate=true"])
    df = df.reset_index(drop=True)
    t = df["t_s"].to_numpy(np.float64)
    routine = df["phase"].isin(ROUTINE_PHASES).to_numpy()
    after = t > t[routine].max()
    label_ok = df["label_ok"].astype(bool).to_numpy()
    direction = df["direction"].to_numpy(np.float64)
    out: dict[str, Any] = {f"{k:g}": {} for k in scales}
    bank = load_all(models)
    for target in TARGETS:
        # Each adapt replaces the last fit; the deployed estimate is read before the first.
        est = bank.estimators[target]
        prior = est.session_prior
        assert prior is not None
        m = np.asarray(estimate_rows(est, df).value, np.float64)
        truth = df[f"true_{target}"].to_numpy(np.float64)
        camera = np.where(label_ok & routine, df[target].to_numpy(np.float64), np.nan)
        for k in scales:
            measured = prior.bin_noise_sd if prior.bin_noise_sd is not None else 1.0
            fit = fit_session(m, camera, prior, "camera", direction, noise_sd=k * measured)
            est.adapt(fit)
            e = estimate_rows(est, df)
            err = np.asarray(e.value, np.float64)[after] - truth[after]
            std = np.asarray(e.std, np.float64)[after]
            ok = np.isfinite(err) & np.isfinite(std)
            out[f"{k:g}"][target] = {
                "sse": float(np.sum(err[ok] ** 2)),
                "n": int(ok.sum()),
                "inside": int(np.sum(np.abs(err[ok]) <= Z95 * std[ok])),
            }
    return out


def loso_choice(run_dir: Path, scales: list[float], models: Path) -> dict[str, Any] | None:
    """Per target, the scale the training sessions choose, as training chooses it
    (:func:`pipeline.train.session_shift.camera_trust` on the deployed estimate: each
    leave-one-session-out fold's held-out session calibrated under the other sessions' prior,
    the least trust within one standard error of the best, never below the routines' own
    scatter of a bin), and each scale's RMSE against the camera labels after the routine."""
    folds = sorted((run_dir / "folds").glob("loso-*/predictions.parquet"))
    if len(folds) < 3:
        return None
    preds = {f.parent.name: pd.read_parquet(f) for f in folds}
    bank = load_all(models)
    out: dict[str, Any] = {}
    for target in TARGETS:
        weight = bank.estimators[target].correction_weight
        rows = {n: (p, *shrunk(p, target, weight)) for n, p in preds.items()}
        priors = session_calibration_priors(rows, target, intervals=False)
        if priors is None:
            continue
        # Each scale against the noise as measured, not the one the priors already chose.
        measured = {n: dataclasses.replace(p, noise_scale={}) for n, p in priors.items()}
        mse = {k: after_routine_mse(rows, target, measured, noise_scale=k) for k in scales}
        out[target] = {
            "chosen": priors["all"].noise_scale.get("camera", 1.0),
            "rmse_deg": {f"{k:g}": float(np.sqrt(np.mean(mse[k]))) for k in scales},
        }
    return out


def pooled(per_session: dict[str, Any], scale: str, target: str) -> dict[str, float]:
    """RMSE (deg) and 95 % coverage over every session's rows."""
    cells = [s[scale][target] for s in per_session.values()]
    n = sum(c["n"] for c in cells)
    return {
        "rmse": float(np.sqrt(sum(c["sse"] for c in cells) / n)) if n else float("nan"),
        "coverage": sum(c["inside"] for c in cells) / n if n else float("nan"),
    }


def table(
    per_session: dict[str, Any], scales: list[float], models: Path, choice: dict[str, Any] | None
) -> list[str]:
    """The study's page: pooled, then each session."""
    lines = [
        "# How far to trust the routine",
        "",
        f"Models: `{models}`. The shipped update of each target fitted on the routine's camera "
        "labels with its noise per bin (`bin_noise_sd`) scaled, scored on the rows after the "
        "routine against the twin's truth: RMSE (deg) / share inside the 95 % interval. Goals of "
        f"the daily path: RMSE <= {GOAL_DEG} deg, coverage {COVERAGE_BAND[0]:.2f}-"
        f"{COVERAGE_BAND[1]:.2f}.",
        "",
        "| sessions | noise scale | " + " | ".join(TARGETS) + " |",
        "|---|---|" + "---|" * len(TARGETS),
    ]
    scopes = {"pooled": per_session, **{n: {n: s} for n, s in per_session.items()}}
    for scope, sessions in scopes.items():
        for k in scales:
            cells = [pooled(sessions, f"{k:g}", t) for t in TARGETS]
            lines.append(
                f"| {scope} | {k:g} | "
                + " | ".join(f"{c['rmse']:.2f} / {c['coverage']:.3f}" for c in cells)
                + " |"
            )
    lines.append("")
    for k in scales:
        cells = {t: pooled(per_session, f"{k:g}", t) for t in TARGETS}
        met = [t for t, c in cells.items() if c["rmse"] <= GOAL_DEG]
        covered = [
            t for t, c in cells.items() if COVERAGE_BAND[0] <= c["coverage"] <= COVERAGE_BAND[1]
        ]
        lines.append(
            f"- noise x {k:g}: RMSE goal met for {', '.join(met) or 'no target'}; coverage in "
            f"the band for {', '.join(covered) or 'no target'}."
        )
    if choice:
        lines += [
            "",
            "What the training sessions would choose (the run's leave-one-session-out folds: each "
            "held-out session calibrated under the others' prior, RMSE against the camera labels "
            "after its routine, deg; chosen as training chooses it: the largest scale within one "
            "standard error of the best, not below the routines' own scatter of a bin), that "
            "choice on the fresh mountings above (RMSE / coverage), and the scale the shipped "
            "models carry (`noise_scale` of their prior):",
            "",
            "| target | "
            + " | ".join(f"x {k:g}" for k in scales)
            + " | chosen | fresh mountings | shipped |",
            "|---|" + "---|" * (len(scales) + 3),
        ]
        bank = load_all(models)
        for t, c in choice.items():
            fresh = pooled(per_session, f"{c['chosen']:g}", t)
            prior = bank.estimators[t].session_prior
            shipped = prior.noise_scale.get("camera", 1.0) if prior is not None else float("nan")
            lines.append(
                f"| {t} | "
                + " | ".join(f"{c['rmse_deg'][f'{k:g}']:.3f}" for k in scales)
                + f" | {c['chosen']:g} | {fresh['rmse']:.2f} / {fresh['coverage']:.3f} "
                f"| {shipped:g} |"
            )
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=ROOT / "models")
    ap.add_argument("--seeds", type=int, nargs=4, default=[401, 402, 403, 404])
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 0.5, 0.25, 0.1])
    ap.add_argument("--run", type=Path, default=ROOT / "outputs" / "fibercal-both")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "routine_trust")
    args = ap.parse_args(argv)
    if not any(args.models.glob("*/versions.json")):
        print(f"error: {args.models}: no exported models (run make all first)", file=sys.stderr)
        return 1
    if any(k <= 0 for k in args.scales):
        print("error: --scales: every scale is above 0", file=sys.stderr)
        return 1
    per_session = {}
    for protocol, seed in zip(PROTOCOLS, args.seeds, strict=True):
        name = f"{protocol}-s{seed}"
        per_session[name] = session_sums(args.models, protocol, seed, args.scales)
        print(f"{name}: scored", flush=True)
    choice = loso_choice(args.run, args.scales, args.models)
    lines = table(per_session, args.scales, args.models, choice)
    write_study(args.out, "\n".join(lines), {"sessions": per_session, "training_choice": choice})
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
