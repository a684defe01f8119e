"""Richer session models than the curve: what the routine can teach (make study-session-model).

Fresh twin mountings (one per protocol) are scored on the same rows under session corrections of
the shipped models fitted on the routine (curve, ridge, boosted trees; camera labels, truth, a
routine extended by the protocol) and an in-session floor. Writes ``reports/session_model/``.
See docs/session_calibration.md ("A richer session model").

    python studies/session_model_floor.py [--models models] [--seeds 401 402 403 404]
"""

from __future__ import annotations

import argparse
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd
from sklearn.ensemble import HistGradientBoostingRegressor

from pipeline.calibrate import estimate_rows
from pipeline.dataset.twin import twin_session
from pipeline.files import write_study
from rig.estimator import load_all
from rig.estimator.session_calibration import ROUTINE_PHASES, fit_session

ROOT = Path(__file__).resolve().parents[1]
PROTOCOLS = ("sweep", "random", "press", "mixed")
TARGETS = ("theta_total_deg", "theta_dip_deg", "theta_pip_deg", "theta_mcp_deg")
#: The rig's inputs the corrections see (beside the curve's estimate and the direction).
INPUTS = ("flexor_mm", "extensor_mm", "flexor_stretch_mm", "extensor_stretch_mm", "intensity_ratio")
#: Ridge penalty of the linear correction on standardised inputs (rows are ~480 routine frames).
RIDGE_LAMBDA = 10.0
#: The routine extended by this much of the session's own protocol, camera-labelled, s.
EXTENSIONS_S = (20.0, 40.0)
#: Interleaved blocks of the in-session floor, s, and their folds.
FLOOR_BLOCK_S = 2.0
FLOOR_FOLDS = 5
MODES = (
    "uncalibrated",
    "curve",
    "curve+ridge",
    "curve+trees",
    "curve+trees (routine truth)",
    *(f"curve+trees (routine+{s:g} s)" for s in EXTENSIONS_S),
    "in-session floor",
)
GOAL_DEG = 0.5


def trees(seed: int = 0) -> HistGradientBoostingRegressor:
    """The nonlinear correction: small boosted trees, deterministic."""
    return HistGradientBoostingRegressor(max_iter=150, min_samples_leaf=10, random_state=seed)


def corrected(
    curve: np.ndarray, inputs: np.ndarray, rows: np.ndarray, y: np.ndarray, model: str
) -> np.ndarray:
    """The curve plus a correction (``ridge`` in the inputs, or ``trees`` in the inputs and the
    curve) fitted on ``rows`` to ``y``."""
    x = np.column_stack([inputs, curve])
    use = rows & np.isfinite(x).all(axis=1) & np.isfinite(y)
    if model == "ridge":
        mu, sd = inputs[use].mean(axis=0), inputs[use].std(axis=0) + 1e-9
        a = np.column_stack([np.ones(len(x)), (inputs - mu) / sd])
        w = np.linalg.solve(
            a[use].T @ a[use] + RIDGE_LAMBDA * np.eye(a.shape[1]), a[use].T @ (y[use] - curve[use])
        )
        return curve + a @ w
    return curve + trees().fit(x[use], y[use] - curve[use]).predict(x)


def session_errors(models: Path, protocol: str, seed: int, skip_s: float) -> dict[str, dict]:
    """Squared-error sums and rows of every mode and target on one fresh mounting."""
    df = twin_session(seed=seed, protocol=protocol, overrides=["protocol.calibrate=true"])
    df = df.reset_index(drop=True)
    t = df["t_s"].to_numpy(np.float64)
    routine = df["phase"].isin(ROUTINE_PHASES).to_numpy()
    t_after = t[routine].max()
    scored = t >= t_after + skip_s
    label_ok = df["label_ok"].astype(bool).to_numpy()
    direction = df["direction"].to_numpy(np.float64)
    inputs = np.column_stack([df[c].to_numpy(np.float64) for c in INPUTS] + [direction])
    out: dict[str, dict] = {m: {} for m in MODES}
    bank = load_all(models)
    for target in TARGETS:
        est = bank.estimators[target]
        m = np.asarray(estimate_rows(est, df).value, np.float64)  # deployed, before the adapt
        truth = df[f"true_{target}"].to_numpy(np.float64)
        camera = np.where(label_ok, df[target].to_numpy(np.float64), np.nan)
        fit = fit_session(
            m, np.where(routine, camera, np.nan), est.session_prior, "camera", direction
        )
        est.adapt(fit)
        curve = np.asarray(estimate_rows(est, df).value, np.float64)
        fitted = partial(corrected, curve, inputs)

        est = {
            "uncalibrated": m,
            "curve": curve,
            "curve+ridge": fitted(routine, camera, "ridge"),
            "curve+trees": fitted(routine, camera, "trees"),
            "curve+trees (routine truth)": fitted(routine, truth, "trees"),
        }
        for s in EXTENSIONS_S:
            extended = routine | ((t > t_after) & (t <= t_after + s))
            est[f"curve+trees (routine+{s:g} s)"] = fitted(extended, camera, "trees")
        floor = np.full(len(df), np.nan)
        block = (t // FLOOR_BLOCK_S).astype(int) % FLOOR_FOLDS
        for k in range(FLOOR_FOLDS):
            rows = scored & (block != k)
            floor[scored & (block == k)] = fitted(rows, truth, "trees")[scored & (block == k)]
        est["in-session floor"] = floor
        for mode, value in est.items():
            e = value[scored] - truth[scored]
            e = e[np.isfinite(e)]
            out[mode][target] = {"sse": float(np.sum(e * e)), "n": int(e.size)}
    return out


def pooled(per_session: dict[str, dict]) -> dict[str, dict[str, float]]:
    """RMSE per mode and target over every session's rows."""
    table: dict[str, dict[str, float]] = {}
    for mode in MODES:
        table[mode] = {}
        for target in TARGETS:
            sse = sum(s[mode][target]["sse"] for s in per_session.values())
            n = sum(s[mode][target]["n"] for s in per_session.values())
            table[mode][target] = float(np.sqrt(sse / n)) if n else float("nan")
    return table


def rmse_table(per_session: dict[str, dict]) -> pd.DataFrame:
    """Pooled, then per session, RMSE (deg) in rows of mode and columns of target."""
    frames = {"pooled": pooled(per_session)}
    for name, s in per_session.items():
        frames[name] = pooled({name: s})
    rows = []
    for scope, table in frames.items():
        for mode in MODES:
            rows.append({"sessions": scope, "session model": mode, **table[mode]})
    return pd.DataFrame(rows)


def markdown(df: pd.DataFrame, skip_s: float, models: Path) -> str:
    head = ["sessions", "session model", *(f"{t} RMSE (deg)" for t in TARGETS)]
    lines = [
        "# A richer session model: what the routine can teach",
        "",
        f"Models: `{models}`. Scored on each session's rows from {skip_s:g} s after its routine "
        f"ends, against the twin's truth. Goal of the daily path: every RMSE <= {GOAL_DEG} deg.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for _, r in df.iterrows():
        cells = [r["sessions"], r["session model"], *(f"{r[t]:.2f}" for t in TARGETS)]
        lines.append("| " + " | ".join(cells) + " |")
    pooled_rows = df[df["sessions"] == "pooled"].set_index("session model")
    met = [m for m in MODES if (pooled_rows.loc[m, list(TARGETS)] <= GOAL_DEG).all()]
    lines += ["", f"Modes meeting every goal, pooled: {', '.join(met) if met else 'none'}."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=ROOT / "models")
    ap.add_argument("--seeds", type=int, nargs=4, default=[401, 402, 403, 404])
    ap.add_argument("--skip-s", type=float, default=max(EXTENSIONS_S))
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "session_model")
    args = ap.parse_args(argv)
    if not any(args.models.glob("*/versions.json")):
        raise SystemExit(f"error: {args.models}: no exported models (run make all first)")
    per_session = {}
    for protocol, seed in zip(PROTOCOLS, args.seeds, strict=True):
        name = f"{protocol}-s{seed}"
        per_session[name] = session_errors(args.models, protocol, seed, args.skip_s)
        print(f"{name}: scored", flush=True)
    df = rmse_table(per_session)
    text = markdown(df, args.skip_s, args.models)
    write_study(args.out, text, {"skip_s": args.skip_s, "rmse_deg": df.to_dict(orient="records")})
    print(text)


if __name__ == "__main__":
    main()
