"""Accuracy on the daily path: fresh twin mountings through ``make session`` and
``LiveEstimator.load_all(session=...)``, scored against the truth after the routine
(``make study-daily-path``).

Each fresh twin session (a new seed, one per protocol) goes through :mod:`pipeline.session`
twice on its mounting: ``labels=none`` (the routine alone), then ``labels=camera`` with the
protocol recorded after the routine (``record_protocol``), which writes the session's whole
table. The three banks, ``load_all(models)`` (uncalibrated), ``load_all(models, session=...,
labels="none")`` and ``labels="camera"``, are scored on that table against the twin's truth:
RMSE, the share of rows inside the 95 % interval and the share flagged valid, per session and
pooled (rows weighted). For the total angle, two totals made from the calibrated joints stand
beside the direct one:

* ``sum``: DIP + PIP + MCP, its variance the sum of theirs;
* ``fused``: the inverse-variance mean of the direct total and the sum (treating them as
  independent).

The models are ``--models`` (default ``models/``, what ``make all`` exports), copied into the
study's folder so the calibrated versions never land beside them. ``--build-models`` trains a
stand-in set first when none are exported: the default model on four twin sessions made
without rendering (:mod:`pipeline.testing`, the label-error model in place of the marker
pipeline), leave-one-session-out. It writes ``reports/daily_path/table.md`` and
``metrics.json``.

    python studies/daily_path.py                       # the models under models/
    python studies/daily_path.py --seeds 401 402 403 404
    python studies/daily_path.py --build-models        # no exported models: a stand-in set
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import session
from pipeline.calibrate import base_versions, estimate_rows
from pipeline.config import compose
from pipeline.error_figures import Z95
from rig.artifact import sha256_file
from rig.estimator import LiveEstimator
from rig.session_calibration import SessionPrior, fit_session

ROOT = Path(__file__).resolve().parents[1]
PROTOCOLS = ("sweep", "random", "press", "mixed")
MODES = ("uncalibrated", "none", "camera")
JOINTS = ("theta_dip_deg", "theta_pip_deg", "theta_mcp_deg")
TOTAL = "theta_total_deg"
#: What the daily path promises with camera labels, on the rows after the routine.
TARGET_RMSE_DEG = 0.5
TARGET_COVERAGE = (0.90, 0.98)
TARGET_VALID = 0.99


def build_models(root: Path) -> Path:
    """A stand-in for ``make all``'s models: the default model on twin sessions 1-4 (mixed,
    with the routine) made without rendering, trained leave-one-session-out and exported."""
    from pipeline import export, train
    from pipeline.testing import write_twin_sessions

    models = root / "stand-in" / "models"
    if models.is_dir() and any(models.iterdir()):
        return models
    base = root / "stand-in"
    write_twin_sessions(base / "processed", (1, 2, 3, 4), "mixed", ["protocol.calibrate=true"])
    overrides = [f"paths.{k}={base / k}" for k in ("processed", "outputs", "reports", "models")]
    overrides.append("split=loso")
    train.run(compose([*overrides, "train.progress=false"]))
    export.run(compose(overrides))
    return models


def base_hashes(models: Path) -> dict[str, str]:
    """The manifest SHA-256 of every target's newest base version under ``models``."""
    return {t: sha256_file(v / "manifest.json") for t, v in base_versions(models).items()}


def record(root: Path, models: Path, protocol: str, seed: int, routine_s: float) -> str:
    """Session ``daily-<protocol>-s<seed>`` through ``make session``: ``none`` on the routine,
    then ``camera`` with the protocol after it (its table is what is scored)."""
    name = f"daily-{protocol}-s{seed}"
    common = [
        f"paths.sessions={root / 'sessions'}", f"paths.models={models}",
        f"paths.raw={root / 'no-training'}", f"paths.processed={root / 'no-training'}",
        f"session={name}", f"rig.seed={seed}", f"protocol={protocol}",
        f"protocol.calibrate_s={routine_s:g}", "capture.progress=false",
        "extract.progress=false", "align.plot=false",
    ]  # fmt: skip
    if not (root / "sessions" / name / f"{name}.parquet").is_file():
        session.run(compose([*common, "labels=none", "overwrite=true"]))
        session.run(compose([*common, "labels=camera", "record_protocol=true", "overwrite=true"]))
    return name


def banks(models: Path, name: str) -> dict[str, dict[str, LiveEstimator]]:
    """The three banks of session ``name``, as the rig loads them."""
    out = {"uncalibrated": LiveEstimator.load_all(models)}
    for labels in ("none", "camera"):
        out[labels] = LiveEstimator.load_all(models, session=name, labels=labels)
    return {mode: dict(bank.estimators) for mode, bank in out.items()}


def figures(value: np.ndarray, std: np.ndarray, valid: np.ndarray, truth: np.ndarray) -> dict:
    """Squared-error sum, inside-interval count, valid count and rows (pooled later)."""
    err = value - truth
    ok = np.isfinite(err) & np.isfinite(std)
    return {
        "sse": float(np.sum(err[ok] ** 2)),
        "inside": int(np.sum(np.abs(err[ok]) <= Z95 * std[ok])),
        "valid": int(np.sum(valid)),
        "n": int(ok.sum()),
        "rows": len(truth),
    }


def score_session(rows: pd.DataFrame, bank: dict[str, LiveEstimator]) -> dict[str, dict]:
    """Each target of ``bank`` on ``rows``, and the totals made from the joints."""
    est: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    out: dict[str, dict] = {}
    for target, e in bank.items():
        r = estimate_rows(e, rows)
        est[target] = tuple(np.asarray(a, dtype) for a, dtype in zip(
            (r.value, r.std, r.valid), (np.float64, np.float64, bool), strict=True))  # fmt: skip
        out[target] = figures(*est[target], rows[f"true_{target}"].to_numpy(np.float64))
    if all(j in est for j in JOINTS) and TOTAL in est:
        truth = rows[f"true_{TOTAL}"].to_numpy(np.float64)
        s_val = sum(est[j][0] for j in JOINTS)
        s_var = sum(est[j][1] ** 2 for j in JOINTS)
        s_ok = np.logical_and.reduce([est[j][2] for j in JOINTS])
        out["total_sum"] = figures(s_val, np.sqrt(s_var), s_ok, truth)
        d_val, d_std, d_ok = est[TOTAL]
        w = s_var / (s_var + d_std**2)
        f_val = w * d_val + (1 - w) * s_val
        f_std = np.sqrt(1.0 / (1.0 / d_std**2 + 1.0 / s_var))
        out["total_fused"] = figures(f_val, f_std, d_ok & s_ok, truth)
    return out


def curve_floor(
    routine: pd.DataFrame, rows: pd.DataFrame, bank: dict[str, LiveEstimator]
) -> dict[str, dict[str, float]]:
    """Why the camera bank errs where it does: per angle target, the RMSE after the routine of
    the session curve (the update's own model: hats over the deployed estimate, the loop's
    half-widths) fitted under a vague prior on the truth, of the routine's rows (``routine
    truth``: a routine with perfect labels) and of the scored rows themselves (``own truth``:
    the floor of the curve model on those rows, whatever the routine)."""
    out: dict[str, dict[str, float]] = {}
    for target, est in bank.items():
        prior = est.session_prior
        if prior is None or not target.startswith("theta_"):
            continue
        vague_sd = (1e3,) * len(prior.knots)
        vague = SessionPrior(prior.knots, 1e3, 1e3, prior.bin_width, {"camera": 1.0},
                             knot_sd=vague_sd, direction_knot_sd=vague_sd)  # fmt: skip
        m = np.asarray(estimate_rows(est, rows).value, np.float64)
        truth = rows[f"true_{target}"].to_numpy(np.float64)
        d = rows["direction"].to_numpy(np.float64)
        figs = {}
        for label, fit_rows in (("routine_truth", routine), ("own_truth", rows)):
            fm = np.asarray(estimate_rows(est, fit_rows).value, np.float64)
            fit = fit_session(fm, fit_rows[f"true_{target}"].to_numpy(np.float64), vague,
                              "camera", fit_rows["direction"].to_numpy(np.float64),
                              noise_sd=1.0)  # fmt: skip
            err = fit.apply(m, 0.0, d)[0] - truth
            ok = np.isfinite(err)
            figs[label] = {"sse": float(np.sum(err[ok] ** 2)), "n": int(ok.sum())}
        out[target] = figs
    return out


def pooled(per_session: list[dict]) -> dict[str, float]:
    n = sum(f["n"] for f in per_session)
    rows = sum(f["rows"] for f in per_session)
    return {
        "rmse": float(np.sqrt(sum(f["sse"] for f in per_session) / max(n, 1))),
        "coverage": sum(f["inside"] for f in per_session) / max(n, 1),
        "valid": sum(f["valid"] for f in per_session) / max(rows, 1),
        "n": n,
    }


def verdict(total: dict[str, float], joints: list[dict[str, float]]) -> list[str]:
    """Each camera-mode criterion, met or not."""
    lo, hi = TARGET_COVERAGE
    every = [total, *joints]
    return [
        f"total RMSE {total['rmse']:.2f} deg <= {TARGET_RMSE_DEG}: "
        + ("met" if total["rmse"] <= TARGET_RMSE_DEG else "NOT met"),
        "each joint RMSE <= 0.5 deg: "
        + ("met" if all(j["rmse"] <= TARGET_RMSE_DEG for j in joints) else "NOT met")
        + " ("
        + ", ".join(f"{j['rmse']:.2f}" for j in joints)
        + " deg)",
        f"95 % coverage within {lo}-{hi}: "
        + ("met" if all(lo <= f["coverage"] <= hi for f in every) else "NOT met")
        + " ("
        + ", ".join(f"{f['coverage']:.3f}" for f in every)
        + ")",
        f">= {TARGET_VALID:.0%} valid: "
        + ("met" if all(f["valid"] >= TARGET_VALID for f in every) else "NOT met"),
    ]


def table(results: dict[str, dict[str, dict[str, dict]]]) -> tuple[str, dict]:
    columns = [TOTAL, *JOINTS, "force_n", "total_sum", "total_fused"]
    columns = [c for c in columns if c in next(iter(results.values()))["camera"]]
    lines = [
        "| session | bank | " + " | ".join(columns) + " |",
        "|---|---|" + "---|" * len(columns),
    ]
    pooled_out: dict[str, dict[str, dict[str, float]]] = {}
    for name in [*results, "pooled"]:
        for mode in MODES:
            cells = []
            for c in columns:
                per = [r[mode][c] for r in results.values()] if name == "pooled" else None
                f = pooled(per) if per is not None else pooled([results[name][mode][c]])
                if name == "pooled":
                    pooled_out.setdefault(mode, {})[c] = f
                cells.append(f"{f['rmse']:.2f} / {f['coverage']:.3f} / {f['valid']:.3f}")
            lines.append(f"| {name} | {mode} | " + " | ".join(cells) + " |")
    return "\n".join(lines), pooled_out


def floor_table(floors: dict[str, dict], camera: dict[str, dict[str, float]]) -> str:
    """The camera bank's pooled RMSE beside what the session curve can reach (pooled)."""
    targets = list(next(iter(floors.values())))
    lines = [
        "Where the camera bank's error comes from (pooled RMSE after the routine, deg): the "
        "session curve fitted on the truth of the routine (a routine with perfect labels), and "
        "on the truth of the scored rows themselves (the curve model's floor on them).\n",
        "| target | camera bank | curve on the routine's truth | curve on the rows' own truth |",
        "|---|---|---|---|",
    ]
    for t in targets:
        cells = []
        for label in ("routine_truth", "own_truth"):
            sse = sum(f[t][label]["sse"] for f in floors.values())
            n = sum(f[t][label]["n"] for f in floors.values())
            cells.append(f"{np.sqrt(sse / max(n, 1)):.2f}")
        lines.append(f"| {t} | {camera[t]['rmse']:.2f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[401, 402, 403, 404])
    ap.add_argument("--routine-s", type=float, default=16.0)
    ap.add_argument("--models", type=Path, default=ROOT / "models")
    ap.add_argument("--build-models", action="store_true")
    ap.add_argument("--root", type=Path, default=ROOT / "data" / "daily_path")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "daily_path")
    args = ap.parse_args()
    args.root.mkdir(parents=True, exist_ok=True)
    shipped = build_models(args.root) if args.build_models else args.models
    if not shipped.is_dir() or not any(shipped.iterdir()):
        raise SystemExit(f"daily_path: no models in {shipped} (make all, or --build-models)")
    models = args.root / "models"
    if models.is_dir() and base_hashes(models) != base_hashes(shipped):
        # Sessions calibrated on other models: their banks and tables are not these models'.
        print(f"daily_path: {shipped} changed since {args.root} was made; starting afresh")
        shutil.rmtree(models)
        shutil.rmtree(args.root / "sessions", ignore_errors=True)
    if not models.is_dir():
        shutil.copytree(shipped, models)
    results: dict[str, dict] = {}
    floors: dict[str, dict] = {}
    for protocol, seed in zip(PROTOCOLS * 8, args.seeds, strict=False):
        name = record(args.root, models, protocol, seed, args.routine_s)
        rows = pd.read_parquet(args.root / "sessions" / name / f"{name}.parquet")
        by_mode = banks(models, name)
        results[name] = {m: score_session(rows, b) for m, b in by_mode.items()}
        routine = pd.read_parquet(
            args.root / "sessions" / name / f"{session.routine_name(name)}.parquet"
        )
        floors[name] = curve_floor(routine, rows, by_mode["uncalibrated"])
        print(f"{name}: {len(rows)} rows after the routine", flush=True)
    text, pooled_out = table(results)
    cam = pooled_out["camera"]
    best = min(("direct", TOTAL), ("sum", "total_sum"), ("fused", "total_fused"),
               key=lambda kv: cam[kv[1]]["rmse"] if kv[1] in cam else np.inf)  # fmt: skip
    checks = verdict(cam[TOTAL], [cam[j] for j in JOINTS])
    versions = {
        t: {"version": e.version, "manifest_sha256": e.manifest_sha256}
        for t, e in banks(models, next(iter(results)))["uncalibrated"].items()
    }
    source = "stand-in (--build-models)" if args.build_models else str(args.models)
    doc = (
        "# The daily path: fresh twin mountings through make session (rows after the routine)\n\n"
        f"Models: {source}; base versions "
        + ", ".join(f"{t} {v['version']}" for t, v in versions.items())
        + f". Routine {args.routine_s:g} s; sessions {', '.join(results)}.\n\n"
        "Each cell: RMSE against the truth (deg; N for force_n) / share inside the 95 % "
        "interval / share flagged valid. `total_sum`: DIP + PIP + MCP of the same bank; "
        "`total_fused`: inverse-variance mean of the direct total and that sum.\n\n"
        + text
        + "\n\nCamera labels, pooled, against the daily path's targets:\n\n"
        + "\n".join(f"- {c}" for c in checks)
        + f"\n- best total with camera labels: {best[0]} "
        f"({cam[best[1]]['rmse']:.2f} deg; direct {cam[TOTAL]['rmse']:.2f} deg)\n"
    )
    doc += "\n" + floor_table(floors, cam) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text(doc)
    metrics = {"models": source, "versions": versions, "routine_s": args.routine_s,
               "sessions": results, "pooled": pooled_out, "checks": checks,
               "best_total": best[0], "curve_floor": floors}  # fmt: skip
    (args.out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    print(doc)


if __name__ == "__main__":
    main()
