"""Is the default data set's unseen-session figure typical? Replicates of it on the twin.

Repeats the unseen-session protocol (train on three sessions, test on a fourth) on ``--groups``
groups of four twin sessions through ``pipeline.train`` and ``pipeline.evaluate``; prints the
total-angle RMSE of fibercal and the thesis recipe, their ratio and every target's coverage.
Writes its table and ``metrics.json`` under ``reports/unseen_session_replicates/``: the recipe's
error per held-out session beside how far its inputs leave the training range, and every
session after its routine in every calibration mode, touch included (docs/results.md).

    python studies/unseen_session_replicates.py --groups 6
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
from joblib import Parallel, delayed

from pipeline import evaluate, train
from pipeline.config import compose
from pipeline.evaluate.baselines import THESIS_FEATURES
from pipeline.evaluate.touch import MODES
from pipeline.files import write_study

ROOT = Path(__file__).resolve().parents[1]

TARGETS = ("theta_total_deg", "theta_dip_deg", "theta_pip_deg", "theta_mcp_deg", "force_n")


def _write_session(root: Path, seed: int) -> None:
    from pipeline.dataset import processed_path, write_processed
    from pipeline.dataset.twin import twin_session, write_twin_sessions
    from pipeline.files import touch_recording
    from pipeline.run_all import TOUCH_ROUTINE

    # Each session starts with the calibration routine, as make all's do; its mounting is
    # recorded again with only the touch routine, as make all's touch_sessions are.
    write_twin_sessions(root / "processed", seeds=[seed], overrides=["protocol.calibrate=true"])
    name = touch_recording(f"twin-s{seed}")
    touch = twin_session(seed, "mixed", session=name, overrides=TOUCH_ROUTINE)
    write_processed(touch, processed_path(root / "routines" / "processed", name))


def run_group(root: Path, seeds: list[int]) -> dict:
    """Train and evaluate one group of sessions leave-one-session-out; the evaluation metrics."""
    processed = root / "processed"
    Parallel(n_jobs=2)(delayed(_write_session)(root, s) for s in seeds)
    cfg = compose([
        f"paths.processed={processed}", f"paths.outputs={root / 'outputs'}",
        f"paths.routines={root / 'routines'}",
        f"paths.reports={root / 'reports'}", f"paths.models={root / 'models'}",
        "split=loso", "run=replicate", "train.progress=false",
        "evaluate.baselines=[thesis,linear,kinematics]", "evaluate.thesis_protocols=false",
        "evaluate.plots=false", "evaluate.cache=false",
    ])  # fmt: skip
    train.run(cfg)
    evaluate.run(cfg)
    m = json.loads((root / "reports" / "replicate" / "metrics.json").read_text())
    m["extrapolation"] = session_extrapolation(processed)
    return m


def session_extrapolation(processed: Path) -> dict[str, dict[str, float]]:
    """Per session: how far its labelled rows leave the thesis inputs' range of the others.

    ``outside_<f>``: share of its rows outside the others' [min, max] of input ``f``;
    ``excess_<f>``: the furthest excursion beyond it, in units of the others' span.
    """
    frames = {p.stem: pd.read_parquet(p) for p in sorted(processed.glob("*.parquet"))}
    frames = {k: v[v["label_ok"].to_numpy(bool)] for k, v in frames.items()}
    out = {}
    for name, test in frames.items():
        rest = pd.concat([v for k, v in frames.items() if k != name], ignore_index=True)
        rec: dict[str, float] = {}
        for f in THESIS_FEATURES:
            lo, hi = float(rest[f].min()), float(rest[f].max())
            x = test[f].to_numpy(np.float64)
            below, above = np.maximum(lo - x, 0.0), np.maximum(x - hi, 0.0)
            rec[f"outside_{f}"] = float(np.mean((below > 0) | (above > 0)))
            rec[f"excess_{f}"] = float(np.max(np.maximum(below, above)) / (hi - lo))
        # The travels follow the same commands in every session; the light at a given flexor
        # travel is what a session changes (bend loss, moment arms, friction): the share of its
        # rows whose intensity ratio leaves the others' band in the same flexor bin, and the
        # furthest, in units of the others' intensity span.
        rec.update(_light_band(test, rest))
        # The angles the session reaches against the others': at the same commanded travels a
        # finger whose arms, springs or friction differ closes further or less far.
        t_all = test["theta_total_deg"].to_numpy(np.float64)
        lo_t, hi_t = float(rest["theta_total_deg"].min()), float(rest["theta_total_deg"].max())
        rec["max_total_deg"] = float(np.max(t_all))
        rec["others_max_total_deg"] = hi_t
        rec["labels_outside"] = float(np.mean((t_all < lo_t) | (t_all > hi_t)))
        rec["any_outside"] = float(
            np.mean(
                np.any(
                    [
                        (test[f].to_numpy() < rest[f].min()) | (test[f].to_numpy() > rest[f].max())
                        for f in THESIS_FEATURES
                    ],
                    axis=0,
                )
            )
        )
        out[name] = rec
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--groups", type=int, default=6)
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "unseen_session_replicates")
    ap.add_argument(
        "--reuse", action="store_true",
        help="read the groups already run into --workdir instead of running them again",
    )  # fmt: skip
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
            kept = work / f"group{g}" / "reports" / "replicate" / "metrics.json"
            if args.reuse and kept.exists():  # a group run before into this --workdir
                m = json.loads(kept.read_text())
                m["extrapolation"] = session_extrapolation(work / f"group{g}" / "processed")
            else:
                m = run_group(work / f"group{g}", seeds)
            rows.append((seeds, m))
            _print_group(seeds, m)
    _print_summary(rows)
    sessions = session_table(rows)
    write_study(args.out, format_table(sessions) + "\n\n" + mode_table(rows), sessions)
    print(f"wrote {args.out / 'table.md'}")


def _light_band(test: pd.DataFrame, rest: pd.DataFrame, bins: int = 24) -> dict[str, float]:
    edges = np.linspace(rest["flexor_mm"].min(), rest["flexor_mm"].max(), bins + 1)
    span = float(rest["intensity_ratio"].max() - rest["intensity_ratio"].min())
    b_rest = np.clip(np.digitize(rest["flexor_mm"], edges) - 1, 0, bins - 1)
    b_test = np.clip(np.digitize(test["flexor_mm"], edges) - 1, 0, bins - 1)
    lo = pd.Series(rest["intensity_ratio"].to_numpy()).groupby(b_rest).min()
    hi = pd.Series(rest["intensity_ratio"].to_numpy()).groupby(b_rest).max()
    x = test["intensity_ratio"].to_numpy(np.float64)
    t_lo = lo.reindex(b_test).to_numpy(np.float64)
    t_hi = hi.reindex(b_test).to_numpy(np.float64)
    excess = np.nan_to_num(np.maximum(t_lo - x, x - t_hi), nan=0.0)
    return {
        "light_outside_band": float(np.mean(excess > 0)),
        "light_excess_band": float(max(np.max(excess), 0.0) / span),
    }


def session_table(rows: list[tuple[list[int], dict]]) -> list[dict]:
    """One record per held-out session: the thesis recipe's and fibercal's RMSE (deg) against
    labels and truth, and its inputs' excursion beyond the other three sessions'."""
    out = []
    t = "theta_total_deg"
    for seeds, m in rows:
        for session, ext in m["extrapolation"].items():
            rec = {"group": f"{seeds[0]}-{seeds[-1]}", "session": session}
            for method in ("thesis", "model"):
                per = m["methods"][method][t]["loso"]
                s = per["per_session"][session]
                rec[f"{method}_rmse_labels_deg"] = s["labels"]["rmse"]
                rec[f"{method}_rmse_truth_deg"] = s.get("truth", {}).get("rmse", float("nan"))
            touch = m.get("touch") or {}
            for mode in MODES:  # the same rows after the routine, every way of calibrating
                fig = (
                    (((touch.get("targets") or {}).get(t) or {}).get(mode) or {})
                    .get("sessions", {})
                    .get(session, {})
                )
                rec[f"{mode}_after_routine_rmse_truth_deg"] = fig.get("rmse_truth", float("nan"))
            if session in touch.get("refused", {}):
                rec["touch_refused"] = touch["refused"][session]
            out.append({**rec, **ext})
    return out


def mode_table(rows: list[tuple[list[int], dict]]) -> str:
    """Every angle target in every mode of :data:`pipeline.evaluate.touch.MODES`, pooled over
    the groups' held-out sessions with a touch recording: RMSE vs truth / coverage / valid."""
    sums: dict[str, dict[str, list[float]]] = {}
    refused = []
    for _, m in rows:
        touch = m.get("touch") or {}
        refused += [f"{s}: {why}" for s, why in touch.get("refused", {}).items()]
        for target, by_mode in (touch.get("targets") or {}).items():
            for mode, fig in by_mode.items():
                if fig["n"]:
                    acc = sums.setdefault(target, {}).setdefault(mode, [0.0, 0.0, 0.0, 0.0])
                    n = fig["n"]
                    acc[0] += n * fig["rmse_truth"] ** 2
                    acc[1] += n * fig["coverage"]
                    acc[2] += n * fig["valid"]
                    acc[3] += n
    scored = sum(len((m.get("touch") or {}).get("sessions", [])) for _, m in rows)
    lines = [
        "## Every mode on the rows after the routine",
        "",
        f"{scored} held-out sessions with a touch recording of their mounting "
        "(`pipeline.evaluate.touch`): the fold's networks uncalibrated, after the session's own "
        "routine with `none` and with the camera's labels, and after the touch routine. RMSE vs "
        "truth (deg; N for force) / 95 % coverage / share flagged valid, pooled by rows.",
        "",
        "| target | " + " | ".join(MODES) + " |",
        "|---|" + "---|" * len(MODES),
    ]
    for target, by_mode in sums.items():
        cells = []
        for mode in MODES:
            a = by_mode.get(mode)
            cells.append(
                f"{np.sqrt(a[0] / a[3]):.2f} / {a[1] / a[3]:.3f} / {a[2] / a[3]:.3f}" if a else "-"
            )
        lines.append(f"| {target} | " + " | ".join(cells) + " |")
    if refused:
        lines += ["", "Refused by the touch routine, not scored: " + "; ".join(refused) + "."]
    return "\n".join(lines)


def format_table(sessions: list[dict]) -> str:
    """The distribution, then every session sorted by the recipe's error."""
    err = np.array([s["thesis_rmse_labels_deg"] for s in sessions])
    q = np.percentile(err, [0, 25, 50, 75, 90, 100])
    lines = [
        "# The thesis recipe's unseen-session RMSE over the replicate sessions",
        "",
        f"{len(err)} held-out sessions (`make study-replicates`): total-angle RMSE against the "
        "labels, deg. Thesis: 5.69 deg on its one unseen session (ch. V 5).",
        "",
        "| min | 25 % | median | 75 % | 90 % | max | mean | sessions > 2x 5.69 |",
        "|---|---|---|---|---|---|---|---|",
        "| " + " | ".join(f"{v:.2f}" for v in q) + f" | {err.mean():.2f} | "
        f"{int(np.sum(err > 2 * 5.69))} |",
        "",
        "Per session, sorted: the recipe's and fibercal's RMSE (deg) and how far the session's "
        "thesis inputs leave the other three sessions' range (share of rows outside; furthest "
        "excursion in units of the training span).",
        "",
        "| group | session | thesis recipe vs labels (deg) | fibercal vs labels (deg) | "
        "fibercal after the routine vs truth, camera / touch (deg) | "
        "largest total: this session / the others (deg) | labels outside the others' range | "
        "light outside the others' band at its flexor travel: rows / furthest (span) | "
        "rows outside the training box | "
        + " | ".join(f"{f}: outside / furthest (span)" for f in THESIS_FEATURES)
        + " |",
        "|---|---|---|---|---|---|---|---|---|" + "---|" * len(THESIS_FEATURES),
    ]
    for s in sorted(sessions, key=lambda r: -r["thesis_rmse_labels_deg"]):
        cells = " | ".join(
            f"{s[f'outside_{f}']:.1%} / {s[f'excess_{f}']:.2f}" for f in THESIS_FEATURES
        )
        lines.append(
            f"| {s['group']} | {s['session']} | {s['thesis_rmse_labels_deg']:.2f} | "
            f"{s['model_rmse_labels_deg']:.2f} | "
            f"{s['camera_after_routine_rmse_truth_deg']:.2f} / "
            f"{s['touch_after_routine_rmse_truth_deg']:.2f} | {s['max_total_deg']:.1f} / "
            f"{s['others_max_total_deg']:.1f} | {s['labels_outside']:.1%} | "
            f"{s['light_outside_band']:.1%} / "
            f"{s['light_excess_band']:.2f} | {s['any_outside']:.1%} | {cells} |"
        )
    lines.append("")
    for key, what in (
        ("labels_outside", "the share of its labels outside the others' range"),
        ("light_outside_band", "the share of rows whose light leaves the others' band"),
        ("light_excess_band", "the light's furthest excursion from the others' band"),
        ("any_outside", "the share of rows outside the training box"),
    ):
        x = np.array([s[key] for s in sessions])
        r = float(np.corrcoef(x, err)[0, 1]) if len(err) > 2 and np.std(x) > 0 else float("nan")
        lines.append(f"Correlation of the recipe's RMSE with {what}: {r:.2f}.")
    return "\n".join(lines)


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
