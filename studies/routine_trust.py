"""How far the session update should trust the routine: its noise per bin scaled down.

The update weighs each routine bin by ``bin_noise_sd``, the rms of the later rows about their
session's own routine curve (what the routine cannot show). This study calibrates the shipped
models on fresh twin mountings (seeds 401-404, one per protocol, made as the session-model
study makes them) with that noise scaled by 1, 0.5, 0.25 and 0.1, and scores the rows after the
routine against the truth: RMSE and the share inside the shipped 95 % interval. Writes
``reports/routine_trust/``. See docs/session_calibration.md ("How far to trust the routine").

    python studies/routine_trust.py [--scales 1 0.5 0.25 0.1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.calibrate import estimate_rows
from pipeline.dataset.twin import twin_session
from pipeline.evaluate.metrics import Z95
from pipeline.files import write_study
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
    for target in TARGETS:
        base = load_all(models).estimators[target]
        prior = base.session_prior
        assert prior is not None
        m = np.asarray(estimate_rows(base, df).value, np.float64)
        truth = df[f"true_{target}"].to_numpy(np.float64)
        camera = np.where(label_ok & routine, df[target].to_numpy(np.float64), np.nan)
        for k in scales:
            fit = fit_session(
                m, camera, prior, "camera", direction, noise_sd=k * prior.noise_sd("camera")
            )
            est = load_all(models).estimators[target]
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


def pooled(per_session: dict[str, Any], scale: str, target: str) -> dict[str, float]:
    """RMSE (deg) and 95 % coverage over every session's rows."""
    cells = [s[scale][target] for s in per_session.values()]
    n = sum(c["n"] for c in cells)
    return {
        "rmse": float(np.sqrt(sum(c["sse"] for c in cells) / n)) if n else float("nan"),
        "coverage": sum(c["inside"] for c in cells) / n if n else float("nan"),
    }


def table(per_session: dict[str, Any], scales: list[float], models: Path) -> list[str]:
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
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=ROOT / "models")
    ap.add_argument("--seeds", type=int, nargs=4, default=[401, 402, 403, 404])
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 0.5, 0.25, 0.1])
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
    lines = table(per_session, args.scales, args.models)
    write_study(args.out, "\n".join(lines), per_session)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
