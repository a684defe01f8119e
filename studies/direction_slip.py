"""How far the loading direction turns after a reversal (``make study-direction``).

The session curve's loop opens with the direction ``d``; a sign jumps the whole loop at a
reversal while the sheath's friction turns over travel. For each turn length (``slip_mm``, 0:
the sign) the run's leave-one-session-out sessions are calibrated on their routine under the
others' prior, and fresh twin mountings (seeds 401-404, one per protocol) under the prior of all
of them: RMSE after the routine (deg). Writes ``reports/direction_slip/``. See
docs/session_calibration.md ("The turn at a reversal").

    python studies/direction_slip.py [--slips 0 0.1 0.2 0.3 0.5 0.75 1 1.5]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.calibrate import estimate_rows
from pipeline.dataset.twin import twin_session
from pipeline.files import write_study
from pipeline.train.session_shift import (
    after_routine_mse,
    session_calibration_priors,
    within_one_se,
)
from rig.estimator import load_all
from rig.estimator.session_calibration import ROUTINE_PHASES, fit_session
from rig.features import DIRECTION_SLIP_MM, direction_from_flexor_mm

ROOT = Path(__file__).resolve().parents[1]
PROTOCOLS = ("sweep", "random", "press", "mixed")
#: The angles: their estimate is the geometry alone, so the direction moves only their curve
#: (the force network reads the direction too, and would need retraining per length).
TARGETS = ("theta_total_deg", "theta_dip_deg", "theta_pip_deg", "theta_mcp_deg")


def with_direction(p: pd.DataFrame, slip_mm: float) -> pd.DataFrame:
    """``p`` with its direction made again from the flexor travel, turning over ``slip_mm``."""
    out = p.sort_values("t_s", kind="stable").reset_index(drop=True)
    out["direction"] = direction_from_flexor_mm(out["flexor_mm"].to_numpy(), slip_mm=slip_mm)
    return out


def training_choice(run_dir: Path, slips: list[float]) -> dict[str, Any] | None:
    """Per turn length, each held-out session's mean squared error after its routine (camera
    labels, the others' prior), per target and summed over the targets; chosen: the shortest
    turn within one standard error (across the sessions) of the best sum. The angles are
    scored as they ship, their kinematic prior alone (``correction_weight`` 0)."""
    folds = sorted((run_dir / "folds").glob("loso-*/predictions.parquet"))
    if len(folds) < 3:
        return None
    preds = {f.parent.name: pd.read_parquet(f) for f in folds}
    mse: dict[float, dict[str, list[float]]] = {}
    priors_all: dict[float, dict[str, Any]] = {}
    for slip in slips:
        rows = {n: with_direction(p, slip) for n, p in preds.items()}
        mse[slip], priors_all[slip] = {}, {}
        for target in TARGETS:
            # The estimate as the angles ship it: their prior alone (correction weight 0), so
            # the choice does not hang on a fold's network, which reads the direction too.
            by_fold = {
                n: (p, p[f"prior_{target}"].to_numpy(np.float64), np.zeros(len(p)))
                for n, p in rows.items()
            }
            priors = session_calibration_priors(by_fold, target, intervals=False)
            if priors is None:
                return None
            mse[slip][target] = after_routine_mse(by_fold, target, priors)
            priors_all[slip][target] = priors["all"]
    summed = {s: list(np.sum([mse[s][t] for t in TARGETS], axis=0)) for s in slips}
    close = within_one_se(summed)
    return {
        "chosen": min(close),
        "rmse_deg": {
            f"{s:g}": {t: float(np.sqrt(np.mean(mse[s][t]))) for t in TARGETS} for s in slips
        },
        "summed_mse": {f"{s:g}": float(np.mean(summed[s])) for s in slips},
        "within_one_se": {f"{s:g}": s in close for s in slips},
        "priors": priors_all,
    }


def fresh_sums(
    models: Path, protocol: str, seed: int, priors: dict[float, dict[str, Any]]
) -> dict[str, dict[str, dict[str, float]]]:
    """Squared errors and rows after the routine per turn length and target on one fresh
    mounting, each length calibrated under the training sessions' prior made with it."""
    df = twin_session(seed=seed, protocol=protocol, overrides=["protocol.calibrate=true"])
    df = df.sort_values("t_s", kind="stable").reset_index(drop=True)
    t = df["t_s"].to_numpy(np.float64)
    routine = df["phase"].isin(ROUTINE_PHASES).to_numpy()
    after = t > t[routine].max()
    label_ok = df["label_ok"].astype(bool).to_numpy()
    bank = load_all(models)
    turned = {slip: with_direction(df, slip) for slip in priors}
    out: dict[str, dict[str, dict[str, float]]] = {f"{slip:g}": {} for slip in priors}
    for target in TARGETS:
        # The deployed estimate, before any fit (each adapt replaces the last): an angle's is
        # the geometry alone, whatever the direction.
        est = bank.estimators[target]
        m = np.asarray(estimate_rows(est, df).value, np.float64)
        truth = df[f"true_{target}"].to_numpy(np.float64)[after]
        camera = np.where(label_ok & routine, df[target].to_numpy(np.float64), np.nan)
        for slip, by_target in priors.items():
            rows = turned[slip]
            d = rows["direction"].to_numpy(np.float64)
            est.adapt(fit_session(m, camera, by_target[target], "camera", d))
            err = np.asarray(estimate_rows(est, rows).value, np.float64)[after] - truth
            ok = np.isfinite(err)
            out[f"{slip:g}"][target] = {"sse": float(np.sum(err[ok] ** 2)), "n": int(ok.sum())}
    return out


def pooled_rmse(per_session: dict[str, Any], slip: str, target: str) -> float:
    cells = [s[slip][target] for s in per_session.values()]
    n = sum(c["n"] for c in cells)
    return float(np.sqrt(sum(c["sse"] for c in cells) / n)) if n else float("nan")


def table(choice: dict[str, Any], fresh: dict[str, Any], slips: list[float]) -> list[str]:
    lines = [
        "# The turn at a reversal: how far the direction turns over travel",
        "",
        "Each turn length (`slip_mm`, flexor travel; 0: the sign) makes the direction again from "
        "the flexor travel; the session curve is fitted on the routine's camera labels and scored "
        "on the rows after the routine. Training: the run's leave-one-session-out sessions, each "
        "under the others' prior, RMSE against the camera labels (deg). Fresh: twin mountings "
        f"{', '.join(fresh)}, under the prior of all training sessions made with the same length, "
        "RMSE against the truth (deg), pooled.",
        "",
        "| slip_mm | " + " | ".join(f"training {t}" for t in TARGETS)
        + " | training: summed MSE (deg^2) | " + " | ".join(f"fresh {t}" for t in TARGETS) + " |",
        "|---|" + "---|" * (2 * len(TARGETS) + 1),
    ]  # fmt: skip
    for s in slips:
        k = f"{s:g}"
        train = [choice["rmse_deg"][k][t] for t in TARGETS]
        new = [pooled_rmse(fresh, k, t) for t in TARGETS]
        mark = " (within one SE)" if choice["within_one_se"][k] else ""
        lines.append(
            f"| {k} | " + " | ".join(f"{v:.3f}" for v in train)
            + f" | {choice['summed_mse'][k]:.3f}{mark} | "
            + " | ".join(f"{v:.3f}" for v in new) + " |"
        )  # fmt: skip
    lines += [
        "",
        f"- Chosen on the training sessions: {choice['chosen']:g} mm (the shortest turn within "
        "one standard error, across the sessions, of the best summed squared error); shipped "
        f"(`rig.features.DIRECTION_SLIP_MM`): {DIRECTION_SLIP_MM:g} mm.",
    ]
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=ROOT / "models")
    ap.add_argument("--run", type=Path, default=ROOT / "outputs" / "fibercal-both")
    ap.add_argument("--seeds", type=int, nargs=4, default=[401, 402, 403, 404])
    ap.add_argument("--slips", type=float, nargs="+",
                    default=[0.0, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5])  # fmt: skip
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "direction_slip")
    args = ap.parse_args(argv)
    if not any(args.models.glob("*/versions.json")):
        print(f"error: {args.models}: no exported models (run make all first)", file=sys.stderr)
        return 1
    if any(s < 0 for s in args.slips):
        print("error: --slips: every length is 0 or more", file=sys.stderr)
        return 1
    choice = training_choice(args.run, args.slips)
    if choice is None:
        print(f"error: {args.run}: needs three or more leave-one-session-out folds with the "
              "routine (run make all first)", file=sys.stderr)  # fmt: skip
        return 1
    fresh = {}
    for protocol, seed in zip(PROTOCOLS, args.seeds, strict=True):
        name = f"{protocol}-s{seed}"
        fresh[name] = fresh_sums(args.models, protocol, seed, choice["priors"])
        print(f"{name}: scored", flush=True)
    lines = table(choice, fresh, args.slips)
    metrics = {k: v for k, v in choice.items() if k != "priors"}
    write_study(args.out, "\n".join(lines), {"training": metrics, "fresh": fresh})
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
