"""Calibration by touch on fresh twin sessions: against truth, beside the other modes, and what
the touches identify (``make study-touch``).

Each seed is one mounting recorded with the touch routine and with the close-and-release one;
``pipeline.calibrate`` adapts the shipped models with ``labels=touch``, ``camera`` and ``none``,
each scored against the twin's truth after its routine; then the touch update is refitted with
fewer touches and with parts switched off. Writes ``reports/touch/table.md`` and
``metrics.json``. See docs/session_calibration.md ("Against truth").

    python studies/touch_calibration.py --models models --seeds 101 102 103 104 105 106
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
from new_session import pooled, score

from pipeline import calibrate
from pipeline.calibrate.touch import later_rows, touch_data, touch_routine_rows
from pipeline.config import compose, validate_config
from pipeline.dataset import processed_path, write_processed
from pipeline.dataset.twin import twin_session
from pipeline.files import write_study
from rig.estimator import LiveEstimator
from rig.estimator.artifact import list_versions
from rig.touch import Mounting, contact_position_mm
from rig.touch_calibration import (
    JOINT_TARGETS,
    TOTAL_TARGET,
    Contact,
    TouchData,
    choose_postures,
    expected_sd,
    fit_touch,
)
from rig.twin import make_twin_rig

ROOT = Path(__file__).resolve().parents[1]
MODES = ("uncalibrated", "none", "camera", "touch")
ANGLES = (TOTAL_TARGET, *JOINT_TARGETS)
#: The second stage axis of the study (vertical, the pad rising from below) and its noise.
SECOND_AXIS_DEG = 90.0
SECOND_AXIS_SD_MM = 0.1


def record(root: Path, name: str, seed: int, protocol: str, touch: bool) -> None:
    out = processed_path(root / "processed", name)
    if out.exists():
        return
    over = ["protocol.calibrate=true", *(["protocol.touch=true"] if touch else [])]
    write_processed(twin_session(seed, protocol, session=name, overrides=over), out)


def cfg_for(root: Path, models: Path, name: str, labels: str, seed: int = 0):
    return validate_config(compose([
        f"rig.seed={seed}",
        f"paths.raw={root / 'raw'}", f"paths.interim={root / 'interim'}",
        f"paths.processed={root / 'processed'}", f"paths.models={models}",
        f"paths.reports={root / 'reports'}", f"session={name}", f"labels={labels}",
        "overwrite=true",
    ]))  # fmt: skip


def bases(models: Path) -> dict[str, Path]:
    return {
        d.name: list_versions(d)[-1][1]
        for d in sorted(p for p in models.iterdir() if p.is_dir())
        if list_versions(d)
    }


def check_models(models: Path) -> None:
    """One line, before anything is recorded, when the models to adapt are not there."""
    have = bases(models) if models.is_dir() else {}
    missing = [t for t in ANGLES if t not in have]
    if missing:
        raise SystemExit(
            f"{models}: no exported model of {', '.join(missing)} (run make all, or pass "
            "--models <folder> with the exported models)"
        )


def subset(data: TouchData, idx: list[int]) -> TouchData:
    return TouchData(
        [data.contacts[i] for i in idx],
        {t: v[idx] for t, v in data.m.items()},
        data.direction[idx],
        data.rest,
    )


def refit_scores(
    models: Path, df: pd.DataFrame, name: str, cfg
) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
    """RMSE of the angle targets after the touch update refitted on the first k touches and
    with parts off; and each joint's posterior sd at its knots (mean over the knots)."""
    base = bases(models)
    rows = touch_routine_rows(df, name)
    later = later_rows(df)
    est = {t: LiveEstimator.load(base[t]) for t in ANGLES}
    priors = {t: e.session_prior for t, e in est.items()}
    data = touch_data(rows, est, cfg.rig.stage.touch, name)
    k_all = len(data.contacts)
    variants: dict[str, tuple[list[int], tuple[str, ...]]] = {
        f"k={k}": (list(range(k)), ("rest", "touch", "total")) for k in range(0, k_all + 1)
    }
    variants["all, no total tie"] = (list(range(k_all)), ("rest", "touch"))
    variants["all, no rest"] = (list(range(k_all)), ("touch", "total"))
    variants["rest only"] = ([], ("rest",))
    # What would close the gap, from the twin's truth at the touches: a second stage axis
    # (vertical, from below: the tip is the lowest point of a flexed finger), or the posture
    # itself known at the touches (e.g. the light at known postures, a hard-stop pose).
    phase = rows["phase"].astype(str).to_numpy()
    names = [p for p in dict.fromkeys(phase) if p.startswith("touch[")]
    at = [np.flatnonzero(phase == nm)[c.before] for nm, c in zip(names, data.contacts, strict=True)]
    truth = np.array([[rows[f"true_{t}"].to_numpy()[i].mean() for t in JOINT_TARGETS] for i in at])
    touch = cfg.rig.stage.touch
    mounting = make_twin_rig(cfg.rig).world.mounting
    # The detected contacts against where the twin's pad met the unloaded tip (mm).
    contact_err = [
        c.position_mm - float(contact_position_mm(th, cfg.rig.finger, touch, mounting))
        for c, th in zip(data.contacts, truth, strict=True)
    ]
    second = dataclasses.replace(touch, axis_deg=SECOND_AXIS_DEG)
    rng = np.random.default_rng(7)
    extra = [
        Contact(
            f"{c.posture}'",
            float(
                contact_position_mm(
                    th, cfg.rig.finger, second, Mounting(0.0, 0.0, mounting.pitch_deg)
                )
            )
            + SECOND_AXIS_SD_MM * rng.standard_normal(),
            c.before,
            c.peak_force_n,
            c.loaded_rows,
            SECOND_AXIS_DEG,
        )
        for c, th in zip(data.contacts, truth, strict=True)
    ]
    flexed = [i for i in range(k_all) if truth[i].sum() > 20.0]  # at rest the pad lies along it
    two = TouchData(
        data.contacts + [extra[i] for i in flexed],
        {t: np.r_[v, v[flexed]] for t, v in data.m.items()},
        np.r_[data.direction, data.direction[flexed]],
        data.rest,
    )
    known = {t: truth[:, j] for j, t in enumerate(JOINT_TARGETS)} | {TOTAL_TARGET: truth.sum(1)}
    out, sds = {}, {}
    fits_by = {
        label: fit_touch(subset(data, idx), priors, cfg.rig.finger, touch, use=use)
        for label, (idx, use) in variants.items()
    }
    fits_by["all, the joints' spreads as trained, the rest pinned to 0"] = fit_touch(
        data, priors, cfg.rig.finger, touch, as_trained=True
    )
    fits_by["all + second axis (simulated, 0.1 mm)"] = fit_touch(two, priors, cfg.rig.finger, touch)
    fits_by["all + posture known at the touches (0.3 deg)"] = fit_touch(
        data, priors, cfg.rig.finger, touch, known=known
    )
    for label, post in fits_by.items():
        out[label] = {}
        for t in ANGLES:
            e = LiveEstimator.load(base[t])
            e.adapt(post.fits[t])
            out[label][t] = score(e, later)["rmse"]
        sds[label] = {
            t: float(
                np.mean(np.sqrt(np.diag(np.asarray(post.fits[t].cov))[: len(post.fits[t].knots)]))
            )
            for t in ANGLES
        }
    sds["contact_error_mm"] = contact_err  # type: ignore[assignment]
    post = fits_by[f"k={k_all}"]
    at_tot = post.fits[TOTAL_TARGET].apply(data.m[TOTAL_TARGET], 0.0)[0]
    sds["light"] = light_ablation(  # type: ignore[assignment]
        rows, later, at, at_tot, truth.sum(axis=1), base[TOTAL_TARGET], post.fits[TOTAL_TARGET]
    )
    return out, sds


#: The light's bend-loss curve per session: the intensity ratio as ``1 + b1 t + b2 t^2`` over
#: the total angle ``t`` (deg; the ratio is 1 at rest), and the grid it is inverted on.
LIGHT_GRID_DEG = np.linspace(0.0, 130.0, 1301)


def light_curve(total_deg: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """``(b1, b2)`` of ``ratio - 1 = b1 t + b2 t^2`` by least squares."""
    a = np.stack([total_deg, total_deg**2], axis=1)
    ok = np.isfinite(ratio) & np.isfinite(total_deg)
    return np.linalg.lstsq(a[ok], ratio[ok] - 1.0, rcond=None)[0]


def light_total_deg(b: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """The total angle the light says under the curve ``b`` (its falling part, inverted)."""
    i = 1.0 + b[0] * LIGHT_GRID_DEG + b[1] * LIGHT_GRID_DEG**2
    i = np.minimum.accumulate(i)
    return np.interp(-ratio, -i, LIGHT_GRID_DEG)


def light_ablation(
    rows: pd.DataFrame,
    later: pd.DataFrame,
    at: list[np.ndarray],
    post_total_deg: np.ndarray,
    true_total_deg: np.ndarray,
    total_base: Path,
    total_fit,
) -> dict[str, float]:
    """Does the light add posture information in touch mode? The session's bend-loss curve
    from the touches (the posture the touch update puts at each, its light), inverted on the
    rows after the routine; beside the touch-calibrated total, their inverse-variance mean,
    and the curve fitted to the twin's truth at the touches and on every later row (floors)."""
    ratio_at = np.array([np.nanmean(rows["intensity_ratio"].to_numpy()[i]) for i in at])
    light = later["intensity_ratio"].to_numpy(np.float64)
    truth = later[f"true_{TOTAL_TARGET}"].to_numpy(np.float64)
    est = LiveEstimator.load(total_base)
    est.adapt(total_fit)
    e = calibrate.estimate_rows(est, later)
    touch_deg, touch_sd = np.asarray(e.value, np.float64), np.asarray(e.std, np.float64)
    b_touch = light_curve(post_total_deg, ratio_at)
    from_touch = light_total_deg(b_touch, light)
    # The light's sd in deg: the spread of the touches about the curve through the slope.
    slope = np.abs(np.gradient(1.0 + b_touch[0] * touch_deg + b_touch[1] * touch_deg**2, touch_deg))
    resid = ratio_at - 1.0 - b_touch[0] * post_total_deg - b_touch[1] * post_total_deg**2
    sd_light = np.maximum(np.sqrt(np.mean(resid**2)), 0.005) / np.maximum(slope, 1e-4)
    w = 1.0 / touch_sd**2 / (1.0 / touch_sd**2 + 1.0 / sd_light**2)
    combined = w * touch_deg + (1.0 - w) * from_touch
    at_truth = light_total_deg(light_curve(true_total_deg, ratio_at), light)
    floor = light_total_deg(light_curve(truth, light), light)

    def rmse(v: np.ndarray) -> float:
        ok = np.isfinite(v) & np.isfinite(truth)
        return float(np.sqrt(np.mean((v[ok] - truth[ok]) ** 2)))

    return {
        "touch": rmse(touch_deg),
        "light, curve from the touches": rmse(from_touch),
        "touch + light (inverse-variance)": rmse(combined),
        "light, curve from the truth at the touches": rmse(at_truth),
        "light, curve from the truth on every later row": rmse(floor),
        "b1_per_deg": float(b_touch[0]),
        "b2_per_deg2": float(b_touch[1]),
    }


def run(args: argparse.Namespace) -> dict:
    root, models = args.root, args.models
    results: dict[str, dict] = {}
    by_k: dict[str, dict] = {}
    sds: dict[str, dict] = {}
    refused: dict[str, str] = {}
    for i, seed in enumerate(args.seeds):
        protocol = args.protocols[i % len(args.protocols)]
        t_name, r_name = f"touch-{protocol}-s{seed}", f"ramp-{protocol}-s{seed}"
        record(root, t_name, seed, protocol, True)
        record(root, r_name, seed, protocol, False)
        res: dict[str, dict] = {}
        try:
            calibrate.run(cfg_for(root, models, t_name, "touch"))
        except calibrate.CalibrateError as exc:  # refused: the earlier models stay in use
            refused[t_name] = str(exc)
            print(f"{t_name}: refused: {exc}", flush=True)
            continue
        for mode, name in (("touch", t_name), ("camera", r_name), ("none", r_name)):
            summary = calibrate.run(cfg_for(root, models, name, mode))
            df = pd.read_parquet(processed_path(root / "processed", name))
            later = later_rows(df)
            for t, v in summary["targets"].items():
                res.setdefault(mode, {})[t] = score(LiveEstimator.load(v["path"]), later)
                if mode == "touch":
                    res.setdefault("uncalibrated", {})[t] = score(
                        LiveEstimator.load(bases(models)[t]), later
                    )
            if mode == "touch":
                res["mounting"] = (summary.get("routine") or {}).get("mounting") or {}
        df = pd.read_parquet(processed_path(root / "processed", t_name))
        routine = df[~df.index.isin(later_rows(df).index)]
        res["routine_s"] = float(df[df["phase"].astype(str).str.startswith("touch[")]["t_s"].max())
        del routine
        by_k[t_name], sds[t_name] = refit_scores(
            models, df, t_name, cfg_for(root, models, t_name, "touch", seed)
        )
        results[t_name] = res
        print(f"{t_name}: done", flush=True)
    return {
        "sessions": results, "by_k": by_k, "posterior_sd": sds, "design": design(models),
        "refused": refused,
    }  # fmt: skip


def design(models: Path) -> list[dict]:
    """The postures the greedy design picks from 10-100 deg for k touches (the rest first),
    and the expected posterior sd of every angle target's curve after them."""
    rig = validate_config(compose([])).rig
    base = bases(models)
    priors = {t: LiveEstimator.load(base[t]).session_prior for t in ANGLES}
    cands = [float(c) for c in range(10, 101, 5)]
    out = []
    for k in range(1, 6):
        chosen = choose_postures(cands, k, priors, rig.finger, rig.stage.touch)
        sd = expected_sd(chosen, priors, rig.finger, rig.stage.touch)
        out.append({"k": k, "totals_deg": chosen, "sd_deg": sd})
    return out


def tables(metrics: dict) -> str:
    res = metrics["sessions"]
    targets = [*ANGLES, "force_n"]
    head = "| session | mode | " + " | ".join(targets) + " |"
    lines = [
        "RMSE vs truth (deg; N for force) / 95 % coverage / valid share, rows after the routine",
        "",
        head,
        "|---|---|" + "---|" * len(targets),
    ]
    for name in [*res, "pooled"]:
        for mode in MODES:
            cells = []
            for t in targets:
                r = pooled(res, mode, t) if name == "pooled" else res[name][mode][t]
                cells.append(f"{r['rmse']:.2f} / {r['coverage']:.2f} / {r['valid']:.3f}")
            lines.append(f"| {name} | {mode} | " + " | ".join(cells) + " |")
    lines += ["", "Touch update refitted in memory: pooled RMSE vs truth (deg) by what it uses", ""]
    variants = list(next(iter(metrics["by_k"].values())))
    lines.append("| variant | " + " | ".join(ANGLES) + " | mean posterior knot sd (deg) |")
    lines.append("|---|" + "---|" * (len(ANGLES) + 1))
    for v in variants:
        cells = []
        for t in ANGLES:
            e = [metrics["by_k"][s][v][t] for s in metrics["by_k"]]
            cells.append(f"{float(np.sqrt(np.mean(np.square(e)))):.2f}")
        sd = [
            np.mean([metrics["posterior_sd"][s][v][t] for s in metrics["posterior_sd"]])
            for t in JOINT_TARGETS
        ]
        lines.append(
            f"| {v} | " + " | ".join(cells) + " | " + " / ".join(f"{x:.2f}" for x in sd) + " |"
        )
    light = [m["light"] for m in metrics["posterior_sd"].values()]
    lines += [
        "",
        "The light in touch mode: the session's bend-loss curve (intensity ratio over the total",
        "angle) fitted at the touches, inverted on the rows after the routine: theta_total_deg",
        "RMSE vs truth (deg), rms over the sessions",
        "",
        "| total angle from | RMSE (deg) |",
        "|---|---|",
    ]
    for key in [k for k in light[0] if not k.startswith("b")]:
        v = float(np.sqrt(np.mean([m[key] ** 2 for m in light])))
        lines.append(f"| {key} | {v:.2f} |")
    lines.append(
        "Bend-loss curve per session (ratio - 1 = b1 t + b2 t^2, t in deg): "
        + "; ".join(
            f"{n} b1 {m['light']['b1_per_deg']:+.5f}/deg, b2 {m['light']['b2_per_deg2']:+.7f}/deg^2"
            for n, m in metrics["posterior_sd"].items()
        )
    )
    errs = np.concatenate([m["contact_error_mm"] for m in metrics["posterior_sd"].values()])
    lines += [
        "",
        f"Detected contact minus the twin's true contact over {errs.size} touches: mean "
        f"{errs.mean():+.3f} mm, rms {np.sqrt(np.mean(errs**2)):.3f} mm, largest "
        f"{np.abs(errs).max():.3f} mm",
    ]
    lines += [
        "",
        "Postures by what they identify (greedy on the total's expected posterior sd, from",
        "10-100 deg commanded total, the rest first): expected posterior sd, rms over knots (deg)",
        "",
        "| k | postures (deg total) | " + " | ".join(ANGLES) + " |",
        "|---|---|" + "---|" * len(ANGLES),
    ]
    for d in metrics["design"]:
        cells = " | ".join(f"{d['sd_deg'][t]:.2f}" for t in ANGLES)
        lines.append(f"| {d['k']} | {', '.join(f'{v:g}' for v in d['totals_deg'])} | {cells} |")
    lines.append("")
    for why in metrics["refused"].values():
        lines.append(f"Refused (not in the tables): {why}")
    lines.append(
        "Routine lengths (s): " + ", ".join(f"{n} {r['routine_s']:.1f}" for n, r in res.items())
    )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=ROOT / "models")
    ap.add_argument("--root", type=Path, default=ROOT / "data" / "study_touch")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "touch")
    ap.add_argument("--seeds", type=int, nargs="+", default=[101, 102, 103, 104, 105, 106])
    ap.add_argument("--protocols", nargs="+", default=["random", "sweep"])
    args = ap.parse_args()
    check_models(args.models)
    # The calibrated versions land in the study's own copy, never beside the shipped models.
    copy = args.root / "models"
    shutil.rmtree(copy, ignore_errors=True)
    shutil.copytree(args.models, copy, ignore=shutil.ignore_patterns(".lock"))
    args.models = copy
    metrics = run(args)
    text = tables(metrics)
    write_study(args.out, text, metrics)
    print(text)


if __name__ == "__main__":
    main()
