"""The figures of an evaluation (``metrics.json``) and the ``report.md`` that presents them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.evaluate.metrics import label_error, regression_metrics
from pipeline.folds import ANGLE_TARGETS, Fold
from pipeline.runs import write_json

THESIS_RMSE_DEG = {"one_session": 1.17, "three_sessions": 2.36, "unseen_session": 5.69}
#: Targets: model / thesis-recipe RMSE on each protocol, and the 95 % coverage band.
RATIO_TARGETS = {"random": 0.7, "loso": 0.5}
COVERAGE_95 = (0.90, 0.98)


def _score(test: pd.DataFrame, target: str, mean: np.ndarray, std: np.ndarray | None) -> dict:
    """Against the labels (label_ok rows for angles) and, where present, the truth."""
    out = {}
    lab = test[target].to_numpy(np.float64).copy()
    if target in ANGLE_TARGETS:
        lab[~test["label_ok"].to_numpy(bool)] = np.nan
    out["labels"] = regression_metrics(lab, mean, std)
    truth = f"true_{target}"
    if truth in test.columns:
        out["truth"] = regression_metrics(test[truth].to_numpy(np.float64), mean, std)
    return out


def _protocol(folds: list[tuple[str, pd.DataFrame, np.ndarray, np.ndarray | None]], target: str):
    """Pooled over the folds' test rows, plus per fold and per session."""
    test = pd.concat([f[1] for f in folds], ignore_index=True)
    mean = np.concatenate([f[2] for f in folds])
    std = None if folds[0][3] is None else np.concatenate([f[3] for f in folds])
    out = _score(test, target, mean, std)
    out["per_fold"] = {name: _score(t, target, m, s) for name, t, m, s in folds}
    per_session = {}
    for session, rows in test.groupby("session").indices.items():
        per_session[session] = _score(
            test.iloc[rows], target, mean[rows], None if std is None else std[rows]
        )
    out["per_session"] = per_session
    return out


def _kind(fold: str) -> str:
    return "loso" if fold.startswith("loso-") else "random" if fold == "random" else "thesis"


def build_metrics(
    info: dict[str, Any],
    df: pd.DataFrame,
    folds: list[Fold],
    preds: dict[str, pd.DataFrame],
    tasks: list[dict[str, Any]],
    results: list[dict[str, Any]],
) -> dict[str, Any]:
    """Every figure of the evaluation, JSON-ready."""
    by_name = {f.name: f for f in folds}
    methods: dict[str, dict[str, dict[str, list]]] = {"model": {}}
    for fold_name, p in preds.items():
        for target in info["targets"]:
            entry = (fold_name, p, p[f"pred_{target}"].to_numpy(), p[f"std_{target}"].to_numpy())
            methods["model"].setdefault(target, {}).setdefault(_kind(fold_name), []).append(entry)
    notes: dict[str, Any] = {}
    thesis_protocol: dict[str, tuple] = {}
    for task, res in zip(tasks, results, strict=True):
        fold = task["fold"]
        test = df.iloc[fold.test].reset_index(drop=True)
        entry = (fold.name, test, np.asarray(res["mean"]), res["std"])
        kind = _kind(fold.name) if fold.name in by_name else "thesis"
        if kind == "thesis":
            thesis_protocol[fold.name] = entry
            continue
        methods.setdefault(task["baseline"], {}).setdefault(task["target"], {}).setdefault(
            kind, []
        ).append(entry)
        note = notes.setdefault(task["baseline"], {"fit_s": 0.0, "fits": 0, "cached": 0})
        note["fit_s"] = round(note["fit_s"] + res["fit_s"], 2)
        note["fits"] += 1
        note["cached"] += int(bool(res.get("cached")))
        # Per target: the angle and force models may read different inputs.
        note.setdefault("features", {})[task["target"]] = list(task["features"])
        if "n_rows_" in res:
            note.setdefault("rows_used", {})[f"{fold.name}/{task['target']}"] = res["n_rows_"]
        if "alpha_" in res:
            note.setdefault("alpha_chosen", {})[f"{fold.name}/{task['target']}"] = res["alpha_"]
    scored = {
        method: {t: {k: _protocol(v, t) for k, v in kinds.items()} for t, kinds in targets.items()}
        for method, targets in methods.items()
    }
    out: dict[str, Any] = {
        "run": info["run"],
        "sessions": info["sessions"],
        "targets": info["targets"],
        "label_error": label_error(df, info["targets"]),
        "methods": scored,
        "baseline_notes": notes,
        "thesis_protocols": _thesis_protocols(thesis_protocol, scored),
    }
    out["excluded_label"] = {
        t: int((~df["label_ok"].to_numpy(bool)).sum())
        for t in info["targets"]
        if t in ANGLE_TARGETS
    }
    out["checks"] = _checks(scored)
    return out


def _rmse(entry: tuple) -> dict[str, float]:
    s = _score(entry[1], "theta_total_deg", entry[2], entry[3])
    return {k: v["rmse"] for k, v in s.items()}


def _thesis_protocols(entries: dict[str, tuple], scored: dict) -> dict[str, Any]:
    """The thesis recipe on the thesis's three protocols, with the published figures beside."""
    out: dict[str, Any] = {}
    one = {n[4:]: _rmse(e) for n, e in entries.items() if n.startswith("one-")}
    three = {n[6:]: _rmse(e) for n, e in entries.items() if n.startswith("three-")}
    loso = scored.get("thesis", {}).get("theta_total_deg", {}).get("loso")
    unseen = {}
    if loso is not None:
        unseen = {f[5:]: {k: v["rmse"] for k, v in m.items()} for f, m in loso["per_fold"].items()}
    for key, per in (("one_session", one), ("three_sessions", three), ("unseen_session", unseen)):
        if not per:
            continue
        lab = float(np.mean([v["labels"] for v in per.values()]))
        rec = {"per": per, "rmse_labels": lab, "thesis_rmse": THESIS_RMSE_DEG[key]}
        if all("truth" in v for v in per.values()):
            rec["rmse_truth"] = float(np.mean([v["truth"] for v in per.values()]))
        rec["ratio_to_thesis"] = lab / THESIS_RMSE_DEG[key]
        rec["within_30_percent"] = bool(0.7 <= rec["ratio_to_thesis"] <= 1.3)
        out[key] = rec
    return out


def _checks(scored: dict) -> dict[str, Any]:
    """The targets for the model on total angle, each with its numbers."""
    model, out = scored["model"], {}
    t = "theta_total_deg"
    for kind, limit in RATIO_TARGETS.items():
        if (
            t not in model
            or kind not in model[t]
            or kind not in scored.get("thesis", {}).get(t, {})
        ):
            continue
        for ref in ("labels", "truth"):
            if ref not in model[t][kind]:
                continue
            mine, thesis = model[t][kind][ref]["rmse"], scored["thesis"][t][kind][ref]["rmse"]
            ratio = mine / thesis
            out[f"{kind}_vs_{ref}"] = {
                "model": mine,
                "thesis": thesis,
                "ratio": ratio,
                "limit": limit,
                "met": bool(ratio <= limit),
            }
        best = min(
            (m[t][kind]["labels"]["rmse"], name)
            for name, m in scored.items()
            if name != "model" and t in m and kind in m[t]
        )
        mine = model[t][kind]["labels"]["rmse"]
        out[f"{kind}_beats_baselines"] = {
            "model": mine,
            "best_baseline": best[1],
            "best_rmse": best[0],
            "met": bool(mine < best[0]),
        }
    cov = {}
    for target, kinds in model.items():
        for kind, m in kinds.items():
            ref = m.get("truth", m["labels"])
            cov[f"{target}/{kind}"] = ref.get("coverage_95")
    vals = [v for v in cov.values() if v is not None and np.isfinite(v)]
    out["coverage_95"] = {
        "values": cov,
        "band": list(COVERAGE_95),
        "met": bool(vals and all(COVERAGE_95[0] <= v <= COVERAGE_95[1] for v in vals)),
    }
    return out


def write_report(
    out_dir: Path,
    metrics: dict[str, Any],
    info: dict[str, Any],
    df: pd.DataFrame,
    preds: dict[str, pd.DataFrame],
    plots: bool,
) -> None:
    """``metrics.json``, the plots and ``report.md`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    figures: list[str] = []
    if plots:
        from pipeline.evaluate.plots import make_plots

        figures = make_plots(out_dir, metrics, df, preds)
    metrics["figures"] = figures
    write_json(out_dir / "metrics.json", metrics)
    (out_dir / "report.md").write_text(render_markdown(metrics))


def _f(x: Any, nd: int = 2) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def _new_session_lines(ns: dict[str, Any]) -> list[str]:
    """The "new session" section: each held-out session after its calibration routine."""
    if not ns:
        return []
    lines = [
        "## New session: after the calibration routine (held-out sessions)",
        "",
        "Each leave-one-session-out fold's model on its unseen session, on the rows after the "
        "routine: as deployed, and calibrated on the routine with the camera's labels or with "
        "what physics fixes alone (`none`), the prior taken from the other sessions. "
        "RMSE vs truth / 95 % coverage.",
        "",
        "| target | uncalibrated | camera | none |",
        "|---|---|---|---|",
    ]
    for target, by_mode in ns.items():
        cells = [
            f"{_f(by_mode[k]['rmse_truth'])} / {_f(by_mode[k]['coverage'])}"
            if k in by_mode else "-"
            for k in ("uncalibrated", "camera", "none")
        ]  # fmt: skip
        lines.append(f"| {target} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _routine_length_lines(rl: dict[str, Any]) -> list[str]:
    """Error against the routine's length: the same mountings after routines of each length."""
    if not rl:
        return []
    targets = list(rl["targets"])
    lines = [
        "### Against the routine's length",
        "",
        f"The mounting{'s' if len(rl['sessions']) > 1 else ''} of {', '.join(rl['sessions'])} "
        "recorded again with only the routine, "
        "once per length; each routine calibrates the session's fold model and is scored on "
        "the session's rows after its own routine (one length is that routine). "
        "RMSE vs truth / 95 % coverage (`routine_length.png`).",
        "",
        "| routine (s) | labels | " + " | ".join(targets) + " |",
        "|---|---|" + "---|" * len(targets),
    ]
    for length_s in rl["lengths_s"]:
        key = f"{length_s:g}"
        for mode in ("camera", "none"):
            cells = []
            for target in targets:
                fig = rl["targets"][target].get(mode, {}).get(key)
                cells.append(f"{_f(fig['rmse_truth'])} / {_f(fig['coverage'])}" if fig else "-")
            lines.append(f"| {key} | {mode} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def render_markdown(m: dict[str, Any]) -> str:
    """The report: thesis protocols, model vs baselines, coverage, labels' own error, figures."""
    lines = [f"# Evaluation of run `{m['run']}`", "", f"Sessions: {', '.join(m['sessions'])}.", ""]
    sp = m["thesis_protocols"]
    if sp:
        lines += [
            "## The thesis recipe on the thesis's protocols (total angle, deg)",
            "",
            "| protocol | thesis (published) | recipe here vs labels | vs truth | ratio |",
            "|---|---|---|---|---|",
        ]
        for key, rec in sp.items():
            lines.append(
                f"| {key.replace('_', ' ')} | {rec['thesis_rmse']:.2f} | {_f(rec['rmse_labels'])} "
                f"| {_f(rec.get('rmse_truth'))} | {_f(rec['ratio_to_thesis'])} |"
            )
        lines += [
            "",
            "Mean over sessions (one session), the first three sessions pooled, and "
            "every leave-one-session-out fold (unseen).",
            "",
        ]
    for target in m["targets"]:
        lines += [
            f"## {target}",
            "",
            "| method | random vs labels | random vs truth | unseen vs labels | unseen vs truth "
            "| R (unseen) | 95 % cover (unseen) |",
            "|---|---|---|---|---|---|---|",
        ]
        for method, targets in m["methods"].items():
            if target not in targets:
                continue
            p = targets[target]
            rnd, los = p.get("random", {}), p.get("loso", {})
            g = lambda d, ref, key="rmse": d.get(ref, {}).get(key)  # noqa: E731
            lines.append(
                f"| {method} | {_f(g(rnd, 'labels'))} | {_f(g(rnd, 'truth'))} | "
                f"{_f(g(los, 'labels'))} | {_f(g(los, 'truth'))} | {_f(g(los, 'truth', 'r'), 4)} | "
                f"{_f(g(los, 'truth', 'coverage_95'))} |"
            )
        lines.append("")
    lines += _new_session_lines(m.get("new_session") or {})
    lines += _routine_length_lines(m.get("routine_length") or {})
    lines += ["## Checks (total angle)", ""]
    for key, c in m["checks"].items():
        if key == "coverage_95":
            vals = ", ".join(f"{k} {_f(v)}" for k, v in c["values"].items())
            state = "met" if c["met"] else "NOT met"
            lines.append(f"- 95 % interval coverage in {c['band']}: {state} ({vals})")
        elif "ratio" in c:
            lines.append(
                f"- {key}: model {_f(c['model'])} / thesis {_f(c['thesis'])} = {_f(c['ratio'])} "
                f"(limit {c['limit']}): {'met' if c['met'] else 'NOT met'}"
            )
        else:
            lines.append(
                f"- {key}: model {_f(c['model'])} vs best baseline {c['best_baseline']} "
                f"{_f(c['best_rmse'])}: {'met' if c['met'] else 'NOT met'}"
            )
    lines += [
        "",
        "## Camera labels against the truth (the floor of any figure vs labels)",
        "",
        "| angle | RMSE | median abs error | max |",
        "|---|---|---|---|",
    ]
    for t, e in m["label_error"].items():
        lines.append(
            f"| {t} | {_f(e['rmse'])} | {_f(e['median_abs_error'])} | {_f(e['max_error'])} |"
        )
    lines += [
        "",
        f"Rows without a usable label (left out of angle training, still scored against "
        f"the truth): {next(iter(m['excluded_label'].values()), 0)}.",
        "",
        "## Baselines",
        "",
    ]
    for name, note in m["baseline_notes"].items():
        extra = ""
        if "rows_used" in note:
            extra = f"; fitted on subsamples of at most {max(note['rows_used'].values())} rows"
        if "alpha_chosen" in note:
            extra += f"; alpha chosen by CV: {sorted(set(note['alpha_chosen'].values()))}"
        if note.get("cached"):
            extra += f"; {note['cached']} of {note['fits']} fits read from the cache"
        lines.append(
            f"- `{name}`: inputs {_inputs(note['features'])}, fit time {note['fit_s']} s{extra}"
        )
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in m.get("figures", [])]
    return "\n".join(lines) + "\n"


def format_summary(m: dict[str, Any]) -> str:
    """A few lines for the terminal."""
    lines = [f"evaluate {m['run']} -> {m.get('report_dir', '')} in {m['timing_s']['evaluate']} s"]
    for key, rec in m["thesis_protocols"].items():
        lines.append(
            f"  thesis recipe {key}: {rec['rmse_labels']:.2f} deg vs labels "
            f"(thesis {rec['thesis_rmse']}, ratio {rec['ratio_to_thesis']:.2f})"
        )
    for key, c in m["checks"].items():
        lines.append(f"  {key}: {'met' if c['met'] else 'NOT met'}")
    return "\n".join(lines)


def _inputs(by_target: dict[str, list[str]]) -> str:
    """One input list when every target used it, else each target's.

    >>> _inputs({"theta_total_deg": ["a", "b"], "force_n": ["a", "b"]})
    "['a', 'b']"
    >>> _inputs({"theta_total_deg": ["a"], "theta_dip_deg": ["a"], "force_n": ["a", "c"]})
    "theta_total_deg, theta_dip_deg: ['a']; force_n: ['a', 'c']"
    """
    lists = {tuple(v) for v in by_target.values()}
    if len(lists) == 1:
        return str(list(next(iter(lists))))
    groups: dict[tuple[str, ...], list[str]] = {}
    for target, feats in by_target.items():
        groups.setdefault(tuple(feats), []).append(target)
    return "; ".join(f"{', '.join(ts)}: {list(f)}" for f, ts in groups.items())
