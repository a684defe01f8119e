"""Accuracy on the daily path (``make study-daily-path``): fresh twin mountings through
``make session`` and ``load_all(session=...)``, scored against the truth.

Each fresh session goes through :mod:`pipeline.session` with ``labels=none`` and with
``labels=camera``; the three banks are scored on its table (RMSE, 95 % coverage, share valid,
per session and pooled), with the totals made from the joints (sum, fused, joint posterior) and
the loads as read. Writes ``reports/daily_path/table.md`` and ``metrics.json``. See
docs/session_calibration.md ("Accuracy on the daily path").

    python studies/daily_path.py [--models models] [--seeds 401 402 403 404] [--build-models]
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline import session
from pipeline.calibrate import base_versions, estimate_rows
from pipeline.config import compose, validate_config
from pipeline.evaluate.metrics import Z95
from pipeline.files import write_study
from rig.estimator import LiveEstimator, load_all
from rig.estimator.artifact import sha256_file
from rig.estimator.session_calibration import ROUTINE_PHASES, SessionPrior, fit_session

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
    from pipeline.dataset.twin import write_twin_sessions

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
    out = {"uncalibrated": load_all(models)}
    for labels in ("none", "camera"):
        out[labels] = load_all(models, session=name, labels=labels)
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


def score_session(
    rows: pd.DataFrame, bank: dict[str, LiveEstimator], routine: pd.DataFrame | None = None
) -> dict[str, dict]:
    """Each target of ``bank`` on ``rows``, and the totals made from the joints; with the
    ``routine``'s labelled rows, the joint posterior too (:func:`joint_posterior`)."""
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
        if routine is not None:
            out.update(joint_posterior(rows, est, routine_residuals(routine, bank)))
    return out


def routine_residuals(routine: pd.DataFrame, bank: dict[str, LiveEstimator]) -> np.ndarray:
    """The calibrated joints' and direct total's errors against the camera labels on the
    routine's labelled rows, one column per target (``JOINTS``, then ``TOTAL``)."""
    ok = routine["label_ok"].astype(bool).to_numpy()
    cols = []
    for t in (*JOINTS, TOTAL):
        value = np.asarray(estimate_rows(bank[t], routine.loc[ok]).value, np.float64)
        cols.append(value - routine.loc[ok, t].to_numpy(np.float64))
    return np.stack(cols, axis=1)


def joint_posterior(
    rows: pd.DataFrame, est: dict[str, tuple[np.ndarray, ...]], residuals: np.ndarray
) -> dict[str, dict]:
    """The joints and their total from the four calibrated estimates under the constraint
    total = DIP + PIP + MCP: the generalised least-squares joints given the estimates
    ``z = (DIP, PIP, MCP, total)`` with error covariance ``S = R o (s s')`` per row (``s`` the
    estimates' stds, ``R`` the correlation of their errors on the routine, ``residuals``):
    ``theta = (H' S^-1 H)^-1 H' S^-1 z``, ``H = [I; 1 1 1]``, its covariance
    ``(H' S^-1 H)^-1``. Figures ``<joint>_joint`` and ``total_joint``."""
    ok = np.isfinite(residuals).all(axis=1)
    corr = np.corrcoef(residuals[ok].T) if ok.sum() > 4 else np.eye(4)
    names = (*JOINTS, TOTAL)
    z = np.stack([est[t][0] for t in names], axis=1)
    sd = np.stack([est[t][1] for t in names], axis=1)
    valid = np.logical_and.reduce([est[t][2] for t in names])
    fin = np.isfinite(z).all(axis=1) & np.isfinite(sd).all(axis=1) & (sd > 0).all(axis=1)
    h = np.vstack([np.eye(3), np.ones((1, 3))])
    theta = np.full((len(rows), 3), np.nan)
    cov = np.full((len(rows), 3, 3), np.nan)
    if fin.any():
        s_inv = np.linalg.inv(corr[None] * sd[fin, :, None] * sd[fin, None, :])
        a = np.einsum("ji,njk,kl->nil", h, s_inv, h)
        b = np.einsum("ji,njk,nk->ni", h, s_inv, z[fin])
        cov[fin] = np.linalg.inv(a)
        theta[fin] = np.einsum("nij,nj->ni", cov[fin], b)
    out = {}
    for k, t in enumerate(JOINTS):
        out[f"{t}_joint"] = figures(
            theta[:, k], np.sqrt(cov[:, k, k]), valid, rows[f"true_{t}"].to_numpy(np.float64)
        )
    total_var = cov.sum(axis=(1, 2))
    out["total_joint"] = figures(
        theta.sum(axis=1), np.sqrt(total_var), valid, rows[f"true_{TOTAL}"].to_numpy(np.float64)
    )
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


def loads_as_read(
    folder: Path, name: str, bank: dict[str, LiveEstimator]
) -> dict[str, dict[str, float]]:
    """What the present loads' low-pass buys: session ``name``'s routine and table aligned
    again from their recordings with the loads as read (``align.load_tau_s=0``), each angle
    target's base version calibrated on that routine's camera labels as ``make session`` does
    (:func:`pipeline.calibrate.fit_target`), scored against the truth after the routine."""
    from pipeline.align import align_recording
    from pipeline.calibrate import fit_target
    from pipeline.recording import read_recording
    from rig.estimator.session_calibration import SessionFit

    cfg = validate_config(compose(["align.load_tau_s=0"]))

    def aligned(n: str) -> pd.DataFrame:
        markers = pd.read_parquet(folder / "interim" / n / "markers.parquet")
        return align_recording(read_recording(folder / f"{n}.mcap"), markers, cfg, n).rows

    routine = aligned(session.routine_name(name))
    routine = routine[routine["phase"].astype(str).isin(ROUTINE_PHASES)].reset_index(drop=True)
    rows = aligned(name)
    out = {}
    for target, est in bank.items():
        if not target.startswith("theta_"):
            continue
        base = LiveEstimator.load(est.artifact.path)
        fit = SessionFit.from_json(fit_target(base, routine, "camera")[0])
        base.adapt(fit)
        e = np.asarray(estimate_rows(base, rows).value, np.float64)
        err = e - rows[f"true_{target}"].to_numpy(np.float64)
        ok = np.isfinite(err)
        out[target] = {"sse": float(np.sum(err[ok] ** 2)), "n": int(ok.sum())}
    return out


def as_read_table(as_read: dict[str, dict], camera: dict[str, dict[str, float]]) -> str:
    """The camera bank's pooled RMSE beside the same with the loads as read."""
    targets = list(next(iter(as_read.values())))
    lines = [
        "The present loads' low-pass (`align.load_tau_s`, the shipped models' front end): the "
        "camera bank's pooled RMSE after the routine (deg) beside the same sessions aligned "
        "again with the loads as read (`load_tau_s=0`) and calibrated the same way.\n",
        "| target | camera bank | loads as read |",
        "|---|---|---|",
    ]
    for t in targets:
        sse = sum(f[t]["sse"] for f in as_read.values())
        n = sum(f[t]["n"] for f in as_read.values())
        lines.append(f"| {t} | {camera[t]['rmse']:.2f} | {np.sqrt(sse / max(n, 1)):.2f} |")
    return "\n".join(lines)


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
    columns = [TOTAL, *JOINTS, "force_n", "total_sum", "total_fused", "total_joint",
               *(f"{j}_joint" for j in JOINTS)]  # fmt: skip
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
                group = results.values() if name == "pooled" else [results[name]]
                per = [r[mode][c] for r in group if c in r[mode]]
                if not per:  # the joint posterior: camera labels only
                    cells.append("-")
                    continue
                f = pooled(per)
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


def invalid_rows(
    rows: pd.DataFrame,
    routine: pd.DataFrame,
    bank: dict[str, LiveEstimator],
    flags: dict[str, LiveEstimator],
) -> dict[str, dict[str, dict[str, float]]]:
    """How the camera ``bank`` errs inside and past the training range: per target, on the rows
    after the routine and on the routine's labelled rows, the squared errors and rows that
    ``flags`` (the uncalibrated bank: the training range alone) flags valid and invalid
    (pooled later)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for target, est in bank.items():
        figs = {}
        for label, r in (("after", rows), ("routine", routine)):
            e = estimate_rows(est, r)
            err = np.asarray(e.value, np.float64) - r[f"true_{target}"].to_numpy(np.float64)
            ok = np.asarray(estimate_rows(flags[target], r).valid, bool)
            fin = np.isfinite(err)
            figs[label] = {
                "sse_valid": float(np.sum(err[ok & fin] ** 2)),
                "n_valid": int((ok & fin).sum()),
                "sse_invalid": float(np.sum(err[~ok & fin] ** 2)),
                "n_invalid": int((~ok & fin).sum()),
                "flexor_stretch_max_mm": float(r["flexor_stretch_mm"].max()),
            }
        out[target] = figs
    return out


def stretch_lines(figs: dict[str, dict], bank: dict[str, LiveEstimator]) -> str:
    """Each session's largest flexor stretch feature after the routine and on its routine,
    against the training range the models record."""
    est = bank[TOTAL]
    j = est.inputs.index("flexor_stretch_mm")
    lo, hi = est.artifact.train_min[j], est.artifact.train_max[j]
    margin = est.range_margin_fraction * (hi - lo)
    per = ", ".join(
        f"{name} {f[TOTAL]['after']['flexor_stretch_max_mm']:.2f} / "
        f"{f[TOTAL]['routine']['flexor_stretch_max_mm']:.2f}"
        for name, f in figs.items()
    )
    return (
        f"Largest flexor stretch feature after the routine / on the routine (mm): {per}; "
        f"the models' training range [{lo:.2f}, {hi:.2f}] +- {margin:.2f} mm."
    )


def pooled_rmse(figs: dict[str, dict], target: str, label: str, sse: str, n: str) -> tuple:
    """RMSE over every session's ``figs[...][target][label]`` (squared-error sum ``sse`` over
    ``n`` rows), and the rows; NaN without rows."""
    total = sum(f[target][label][sse] for f in figs.values())
    rows = sum(f[target][label][n] for f in figs.values())
    return (float(np.sqrt(total / rows)) if rows else float("nan")), rows


def invalid_table(figs: dict[str, dict]) -> str:
    """The camera bank's RMSE on the rows inside and past the training range, after the
    routine and on the routine's own labelled rows (pooled over the sessions)."""
    targets = list(next(iter(figs.values())))
    lines = [
        "The camera bank inside and past the training range: its RMSE vs truth (deg; N for "
        "force_n) on the rows the uncalibrated bank flags valid and invalid (rows in brackets), "
        "after the routine and on the routine's own labelled rows, pooled.\n",
        "| target | after: valid | after: invalid | routine: valid | routine: invalid |",
        "|---|---|---|---|---|",
    ]
    for t in targets:
        cells = []
        for label in ("after", "routine"):
            for kind in ("valid", "invalid"):
                rmse, n = pooled_rmse(figs, t, label, f"sse_{kind}", f"n_{kind}")
                cells.append(f"{rmse:.2f} ({n})" if n else f"- ({n})")
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def top_of_sweep(seed: int) -> dict[str, float]:
    """Mounting ``seed``'s flexor tension at rest and at the top of a quasi-static 0-120 deg
    close (the twin's statics and sheath friction, winding in), N, and the tendon's stretch
    between them, mm: the fibre's own (``E(F)``, rig.fibre) and the linear 0.35 mm/N the
    estimator's feature uses."""
    import dataclasses

    from rig.kinematics import tendon_excursions
    from rig.twin.clocks import TwinClock
    from rig.twin.world import World

    cfg = validate_config(compose([])).rig
    world = World(dataclasses.replace(cfg, seed=seed), TwinClock())
    total = cfg.finger.total_angle_deg[1]
    share = cfg.finger.coupling
    joints = (total * share.dip, total * share.pip, total * share.mcp)
    flexor_mm, extensor_mm = (float(v) for v in tendon_excursions(*joints, cfg.finger))
    rest = world.statics.solve(0.0, 0.0, np.zeros(3))
    state, prev = rest, (0.0, 0.0)
    for k in np.linspace(0.0, 1.0, 61)[1:]:
        xf, xe = k * flexor_mm, k * extensor_mm
        gf, ge = world.friction.update(xf - prev[0], xe - prev[1], state)
        state, prev = world.statics.solve(xf, xe, state.theta_rad, gf, ge), (xf, xe)
    compliance = cfg.finger.tendon_compliance_mm_per_n
    return {"rest_n": rest.flexor_n, "top_n": state.flexor_n,
            "stretch_fibre_mm": state.flexor_stretch_mm - rest.flexor_stretch_mm,
            "stretch_linear_mm": compliance * (state.flexor_n - rest.flexor_n)}  # fmt: skip


def mountings(train_seeds: list[int], fresh_seeds: list[int], draws: int) -> dict:
    """The training mountings' top-of-sweep tension against what fresh mountings draw
    (``draws`` seeds from 10000), with the study's own fresh sessions beside them."""
    train = {s: top_of_sweep(s) for s in train_seeds}
    fresh = {s: top_of_sweep(s) for s in fresh_seeds}
    pop = [top_of_sweep(s) for s in range(10000, 10000 + draws)]
    top = np.array([p["top_n"] for p in pop])
    train_max = max(f["top_n"] for f in train.values())
    return {"train": train, "fresh": fresh, "draws": draws,
            "population_top_n": {f"q{q:g}": float(np.quantile(top, q / 100))
                                 for q in (0, 10, 50, 90, 99, 100)},
            "share_above_train_max": float(np.mean(top > train_max))}  # fmt: skip


def mountings_table(m: dict) -> str:
    q = m["population_top_n"]
    lines = [
        "Mountings: the flexor's tension at the top of a quasi-static 0-120 deg close (the "
        "twin's statics and sheath friction, N) and its stretch from rest (mm): the fibre's "
        "E(F) (rig.fibre) and the estimator's linear 0.35 mm/N.\n",
        "| mounting | tension at rest (N) | at the top (N) | stretch, E(F) (mm) "
        "| stretch, linear (mm) |",
        "|---|---|---|---|---|",
    ]
    for kind in ("train", "fresh"):
        for seed, f in m[kind].items():
            lines.append(
                f"| {kind} seed {seed} | {f['rest_n']:.2f} | {f['top_n']:.2f} | "
                f"{f['stretch_fibre_mm']:.2f} | {f['stretch_linear_mm']:.2f} |"
            )
    lines.append(
        f"\n{m['draws']} fresh mountings drawn: tension at the top "
        + ", ".join(f"{k} {v:.2f}" for k, v in q.items())
        + f" N; {m['share_above_train_max']:.1%} above the highest training mounting's."
    )
    return "\n".join(lines)


def fibre_stretch(rows: pd.DataFrame, finger: Any) -> pd.DataFrame:
    """``rows`` with both stretch features from the fibre's ``E(F)`` (rig.fibre) instead of the
    linear compliance: the same tension change over the nominal pre-tension (the middle of
    ``finger.pretension_n``)."""
    from rig.fibre import FibreTendon

    tendon = FibreTendon(finger.fibre)
    f0 = float(np.mean(finger.pretension_n))
    out = rows.copy()
    for col in ("flexor_stretch_mm", "extensor_stretch_mm"):
        change_n = out[col].to_numpy(np.float64) / finger.tendon_compliance_mm_per_n
        tension = np.clip(f0 + change_n, 0.0, None)
        out[col] = [tendon.stretch_mm(f) - tendon.stretch_mm(f0) for f in tension]
    return out


def fibre_scores(
    rows: pd.DataFrame, routine: pd.DataFrame, bank: dict[str, LiveEstimator], finger: Any
) -> dict[str, dict[str, dict[str, float]]]:
    """The shipped models fed stretch features from ``E(F)`` (:func:`fibre_stretch`), as they
    are (no retraining; the total, PIP and MCP estimates are their stretch prior alone where
    the correction weight is 0), uncalibrated and calibrated on the routine's camera labels as
    ``make session`` does; with the linear features beside them, the same way."""
    from pipeline.calibrate import fit_target
    from rig.estimator.session_calibration import SessionFit

    out: dict[str, dict[str, dict[str, float]]] = {}
    for label, f in (("linear", lambda r: r), ("fibre", lambda r: fibre_stretch(r, finger))):
        r, rt = f(rows), f(routine)
        for target, est in bank.items():
            if not target.startswith("theta_"):
                continue
            base = LiveEstimator.load(est.artifact.path)
            truth = r[f"true_{target}"].to_numpy(np.float64)
            u = np.asarray(estimate_rows(base, r).value, np.float64) - truth
            base.adapt(SessionFit.from_json(fit_target(base, rt, "camera")[0]))
            e = np.asarray(estimate_rows(base, r).value, np.float64) - truth
            ok = np.isfinite(u) & np.isfinite(e)
            out.setdefault(target, {})[label] = {
                "sse_uncalibrated": float(np.sum(u[ok] ** 2)),
                "sse_camera": float(np.sum(e[ok] ** 2)), "n": int(ok.sum()),
                "flexor_stretch_max_mm": float(np.nanmax(r["flexor_stretch_mm"])),
            }  # fmt: skip
    return out


def fibre_table(figs: dict[str, dict]) -> str:
    targets = list(next(iter(figs.values())))
    lines = [
        "The stretch features from the fibre's E(F) instead of 0.35 mm/N, on the shipped models "
        "as they are (not retrained): pooled RMSE vs truth after the routine (deg), "
        "uncalibrated and with camera labels.\n",
        "| target | linear: uncalibrated | E(F): uncalibrated | linear: camera | E(F): camera |",
        "|---|---|---|---|---|",
    ]
    for t in targets:
        cells = []
        for key in ("sse_uncalibrated", "sse_camera"):
            for label in ("linear", "fibre"):
                cells.append(f"{pooled_rmse(figs, t, label, key, 'n')[0]:.2f}")
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[401, 402, 403, 404])
    ap.add_argument("--routine-s", type=float, default=16.0)
    ap.add_argument("--models", type=Path, default=ROOT / "models")
    ap.add_argument("--build-models", action="store_true")
    ap.add_argument("--root", type=Path, default=ROOT / "data" / "daily_path")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "daily_path")
    ap.add_argument(
        "--train-seeds",
        type=int,
        nargs="+",
        default=[1, 2, 3, 4],
        help="the training mountings (make all's twin-s1..s4)",
    )
    ap.add_argument(
        "--mountings",
        type=int,
        default=200,
        help="fresh mountings drawn for the top-of-sweep tension",
    )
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
    as_read: dict[str, dict] = {}
    invalid: dict[str, dict] = {}
    fibre: dict[str, dict] = {}
    finger = validate_config(compose([])).rig.finger
    for protocol, seed in zip(PROTOCOLS * 8, args.seeds, strict=False):
        name = record(args.root, models, protocol, seed, args.routine_s)
        rows = pd.read_parquet(args.root / "sessions" / name / f"{name}.parquet")
        by_mode = banks(models, name)
        routine = pd.read_parquet(
            args.root / "sessions" / name / f"{session.routine_name(name)}.parquet"
        )
        labelled = routine[routine["phase"].astype(str).isin(ROUTINE_PHASES)]
        results[name] = {
            m: score_session(rows, b, labelled if m == "camera" else None)
            for m, b in by_mode.items()
        }
        floors[name] = curve_floor(routine, rows, by_mode["uncalibrated"])
        as_read[name] = loads_as_read(args.root / "sessions" / name, name, by_mode["uncalibrated"])
        invalid[name] = invalid_rows(rows, labelled, by_mode["camera"], by_mode["uncalibrated"])
        fibre[name] = fibre_scores(rows, labelled, by_mode["uncalibrated"], finger)
        print(f"{name}: {len(rows)} rows after the routine", flush=True)
    text, pooled_out = table(results)
    cam = pooled_out["camera"]
    best = min(("direct", TOTAL), ("sum", "total_sum"), ("fused", "total_fused"),
               ("joint posterior", "total_joint"),
               key=lambda kv: cam[kv[1]]["rmse"] if kv[1] in cam else np.inf)  # fmt: skip
    checks = verdict(cam[TOTAL], [cam[j] for j in JOINTS])
    joint_checks = (
        verdict(cam["total_joint"], [cam[f"{j}_joint"] for j in JOINTS])
        if "total_joint" in cam
        else []
    )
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
        "`total_fused`: inverse-variance mean of the direct total and that sum (as if "
        "independent); `total_joint`, `<joint>_joint` (camera labels): the joint posterior, the "
        "joints and their total from the four calibrated estimates under total = DIP + PIP + "
        "MCP, their errors correlated as on the routine (generalised least squares).\n\n"
        + text
        + "\n\nCamera labels, pooled, against the daily path's targets:\n\n"
        + "\n".join(f"- {c}" for c in checks)
        + (
            "\n\nThe same targets with the joint posterior:\n\n"
            + "\n".join(f"- {c}" for c in joint_checks)
            if joint_checks
            else ""
        )
        + f"\n- best total with camera labels: {best[0]} "
        f"({cam[best[1]]['rmse']:.2f} deg; direct {cam[TOTAL]['rmse']:.2f} deg)\n"
    )
    doc += "\n" + floor_table(floors, cam) + "\n"
    doc += "\n" + as_read_table(as_read, cam) + "\n"
    doc += "\n" + invalid_table(invalid) + "\n"
    doc += "\n" + stretch_lines(invalid, banks(models, next(iter(results)))["uncalibrated"]) + "\n"
    mounts = mountings(args.train_seeds, list(args.seeds), args.mountings)
    doc += "\n" + mountings_table(mounts) + "\n"
    doc += "\n" + fibre_table(fibre) + "\n"
    metrics = {"models": source, "versions": versions, "routine_s": args.routine_s,
               "sessions": results, "pooled": pooled_out, "checks": checks,
               "joint_posterior_checks": joint_checks, "best_total": best[0],
               "curve_floor": floors, "loads_as_read": as_read, "invalid_rows": invalid,
               "mountings": mounts, "fibre_stretch": fibre}  # fmt: skip
    write_study(args.out, doc, metrics)
    print(doc)


if __name__ == "__main__":
    main()
