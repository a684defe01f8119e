"""The figures of an evaluation (``metrics.json``) and the ``report.md`` that presents them.

What the tables mean and how to read them: docs/results.md; the figures' definitions:
docs/design.md §7.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.evaluate.deployed import Estimates, beside_recipe
from pipeline.evaluate.goals import build_checks, first_design_ratios, load_goals, losses, unit_of
from pipeline.evaluate.metrics import label_error, regression_metrics
from pipeline.folds import ANGLE_TARGETS, Fold
from pipeline.runs import write_json

#: The thesis's figures (ch. V 4.2): total-angle RMSE, deg, of its three protocols.
THESIS_RMSE_DEG = {"one_session": 1.17, "three_sessions": 2.36, "unseen_session": 5.69}
#: The target the thesis's protocols and the checks of the thesis are on.
TOTAL = "theta_total_deg"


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
    deployed: Estimates | None = None,
    goals: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Every figure of the evaluation, JSON-ready. ``deployed``: fibercal as deployed on every
    row (:func:`pipeline.evaluate.deployed.deployed_estimates`), set beside the thesis recipe;
    ``goals``: the goals checked (default ``configs/evaluation/goals.yaml``). The checks need
    ``new_session`` and are added by :func:`add_checks` once it is in."""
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
        # Every fit counts, the thesis protocols' too: the notes say what the run fitted; per
        # target its inputs (the angle and force models may read different ones).
        note = notes.setdefault(task["baseline"], {"fit_s": 0.0, "fits": 0, "cached": 0})
        note["fit_s"] = round(note["fit_s"] + res["fit_s"], 2)
        note["fits"] += 1
        note["cached"] += int(bool(res.get("cached")))
        note.setdefault("features", {})[task["target"]] = list(task["features"])
        if kind == "thesis" or (
            kind == "loso" and task["baseline"] == "thesis" and task["target"] == TOTAL
        ):
            thesis_protocol[fold.name] = (entry, fold.test)
        if kind == "thesis":
            continue
        methods.setdefault(task["baseline"], {}).setdefault(task["target"], {}).setdefault(
            kind, []
        ).append(entry)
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
        "thesis_protocols": _thesis_protocols(thesis_protocol, df, deployed or {}),
    }
    out["excluded_label"] = {
        t: int((~df["label_ok"].to_numpy(bool)).sum())
        for t in info["targets"]
        if t in ANGLE_TARGETS
    }
    out["goals"] = goals if goals is not None else load_goals()
    return out


def add_checks(m: dict[str, Any]) -> dict[str, Any]:
    """``checks`` (the goals that stand, :func:`pipeline.evaluate.goals.build_checks`),
    ``first_design_targets`` (context) and ``losses`` of ``m``, from its figures."""
    m["checks"] = build_checks(m, m["goals"])
    m["first_design_targets"] = first_design_ratios(m, m["goals"])
    m["losses"] = losses(m)
    return m


def _rmse(entry: tuple) -> dict[str, float]:
    s = _score(entry[1], TOTAL, entry[2], entry[3])
    return {k: v["rmse"] for k, v in s.items()}


def _mean_of(groups: list[dict[str, Any]], key: str) -> float | None:
    vals = [g[key] for g in groups if g.get(key) is not None]
    return float(np.mean(vals)) if vals and len(vals) == len(groups) else None


def _after_routine(per: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The groups' figures after the routine, averaged over the groups as the protocol's."""
    groups = [g for g in per.values() if g is not None]
    if not groups or len(groups) != len(per):
        return None
    out: dict[str, Any] = {
        "recipe": {k: _mean_of([g["recipe"] for g in groups], k)
                   for k in ("rmse_labels", "rmse_truth")},
        "fibercal": {},
        "per": per,
    }  # fmt: skip
    for mode in groups[0]["fibercal"]:
        figs = [g["fibercal"][mode] for g in groups]
        out["fibercal"][mode] = {
            k: _mean_of(figs, k) for k in ("rmse_labels", "rmse_truth", "coverage")
        }
    return out


def _thesis_protocols(
    entries: dict[str, tuple[tuple, np.ndarray]], df: pd.DataFrame, deployed: Estimates
) -> dict[str, Any]:
    """The thesis recipe on the thesis's three protocols, with the published figures beside,
    and (with ``deployed``) fibercal as deployed and uncalibrated on the same rows after the
    routine (``after_routine``); each protocol's figure is the mean over its groups."""
    out: dict[str, Any] = {}
    prefixes = (("one_session", "one-"), ("three_sessions", "three-"), ("unseen_session", "loso-"))
    for key, prefix in prefixes:
        mine = {n: e for n, e in entries.items() if n.startswith(prefix)}
        if not mine:
            continue
        per = {n.removeprefix(prefix): _rmse(entry) for n, (entry, _) in mine.items()}
        lab = float(np.mean([v["labels"] for v in per.values()]))
        rec = {"per": per, "rmse_labels": lab, "thesis_rmse": THESIS_RMSE_DEG[key]}
        if all("truth" in v for v in per.values()):
            rec["rmse_truth"] = float(np.mean([v["truth"] for v in per.values()]))
        rec["ratio_to_thesis"] = lab / THESIS_RMSE_DEG[key]
        rec["within_30_percent"] = bool(0.7 <= rec["ratio_to_thesis"] <= 1.3)
        after = _after_routine(
            {
                n.removeprefix(prefix): beside_recipe(df, test, entry[2], deployed)
                for n, (entry, test) in mine.items()
            }
        )
        if after is not None:
            rec["after_routine"] = after
        out[key] = rec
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


def _u(target: str) -> str:
    """`` (unit)`` of a target, for a column or an axis."""
    unit = unit_of(target)
    return f" ({unit})" if unit else ""


def _modes(by_mode: dict[str, Any]) -> list[str]:
    """The calibration modes present, in :data:`rig.estimator.session_calibration.INTERVAL_MODES`
    order (uncalibrated, then each routine's labels), any other mode after them: a new mode is a
    new column."""
    from rig.estimator.session_calibration import INTERVAL_MODES

    known = [m for m in INTERVAL_MODES if m in by_mode]
    return known + sorted(set(by_mode) - set(INTERVAL_MODES))


def _verdict(met: bool | None) -> str:
    return "not measured" if met is None else "met" if met else "**NOT met**"


def _checks_lines(m: dict[str, Any]) -> list[str]:
    """The goals that stand, each cell with its goal value and verdict; then the first design
    targets as context."""
    lines = [
        "## Checks: the goals that stand",
        "",
        "From `configs/evaluation/goals.yaml`; every cell marked with its goal.",
        "",
        "| check | cell | measured | goal | verdict |",
        "|---|---|---|---|---|",
    ]
    for key, c in m["checks"].items():
        if not c["cells"]:
            lines.append(f"| `{key}` | - | - | - | {c.get('note', _verdict(None))} |")
        for cell in c["cells"]:
            unit = f" {cell['unit']}" if cell["unit"] and cell["value"] is not None else ""
            lines.append(
                f"| `{key}` | {cell['name']} | {_f(cell['value'])}{unit} | {cell['goal']}"
                f"{' ' + cell['unit'] if cell['unit'] else ''} | {_verdict(cell['met'])} |"
            )
    lines.append("")
    for key, c in m["checks"].items():
        note = f"; {c['note']}" if c.get("note") and c["cells"] else ""
        lines.append(f"- `{key}`: {c['goal']}: {_verdict(c['met'])} (source: {c['source']}){note}")
    ctx = m.get("first_design_targets") or {}
    if ctx:
        lines += [
            "",
            "Context, not checks: the first design targets, fibercal uncalibrated over the "
            "thesis recipe retrained here on the total angle (the random split tests on the "
            "sessions both trained on, so its ratio says little about a new mounting):",
            "",
            "| protocol vs reference | fibercal (deg) | thesis recipe (deg) | ratio "
            "| once aimed at |",
            "|---|---|---|---|---|",
        ]
        for key, c in ctx.items():
            lines.append(
                f"| {key.replace('_', ' ')} | {_f(c['model'])} | {_f(c['thesis'])} | "
                f"{_f(c['ratio'])} | <= {c['aimed_at']:g} |"
            )
    return [*lines, ""]


_THESIS_KEYS = ("one_session", "three_sessions", "unseen_session")
_WHERE = {
    "random": "random split",
    "loso": "unseen session",
    "one_session": "thesis protocol one session, after the routine",
    "three_sessions": "thesis protocol three sessions, after the routine",
    "unseen_session": "thesis protocol unseen session, after the routine",
}


def _who(mode: str, where: str) -> str:
    if mode != "uncalibrated":
        return f"fibercal after the `{mode}` routine"
    return "fibercal uncalibrated" if where in _THESIS_KEYS else "fibercal"


def loss_sentences(m: dict[str, Any]) -> list[str]:
    """Each entry of ``m["losses"]`` in words, one sentence per place, target and reference:
    fibercal against every method below it, or every fibercal mode above the recipe."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for loss in m.get("losses") or []:
        groups.setdefault((loss["where"], loss["target"], loss["ref"]), []).append(loss)
    out = []
    for (where, target, ref), items in groups.items():
        unit = items[0]["unit"]
        head = f"{_WHERE.get(where, where)}, `{target}` vs {ref}: "
        if len({i["fibercal"] for i in items}) == 1:  # one fibercal, beaten by each of these
            beaten = ", ".join(
                f"{i['to']} {_f(i['their_rmse'])} {unit}"
                for i in sorted(items, key=lambda i: i["their_rmse"])
            )
            who = _who(items[0]["fibercal"], where)
            out.append(f"{head}{who} {_f(items[0]['rmse'])} {unit} loses to {beaten}")
            continue
        ours = " and ".join(f"{_who(i['fibercal'], where)} {_f(i['rmse'])} {unit}" for i in items)
        out.append(f"{head}{ours} lose to {items[0]['to']} {_f(items[0]['their_rmse'])} {unit}")
    return out


def _losses_lines(m: dict[str, Any]) -> list[str]:
    said = loss_sentences(m)
    lines = ["## Where fibercal loses", ""]
    if not said:
        return [*lines, "Nowhere: fibercal's RMSE is the lowest in every table below.", ""]
    lines.append(
        "Every table cell where another method's RMSE is below fibercal's (the per-target "
        "tables: fibercal as trained, before any routine; the thesis's protocols: each mode "
        "against the recipe on the same rows, where on one and three sessions the recipe "
        "trained on 70 % of those very sessions and fibercal never saw them):"
    )
    return [*lines, "", *[f"- {s}" for s in said], ""]


def _thesis_lines(m: dict[str, Any]) -> list[str]:
    """The recipe on the thesis's protocols, fibercal as deployed and uncalibrated beside it,
    and why the recipe has two figures on a random split."""
    sp = m["thesis_protocols"]
    if not sp:
        return []
    modes = next(
        (_modes(r["after_routine"]["fibercal"]) for r in sp.values() if "after_routine" in r), []
    )
    lines = [
        "## The thesis's protocols (total angle, deg)",
        "",
        "The thesis recipe retrained here on the thesis's three protocols, beside the published "
        "figures: one session 70/30 (mean over the sessions), the first three sessions pooled "
        "70/30, and every leave-one-session-out fold (unseen; mean over the folds). "
        "Recipe RMSE on every test row, vs labels / vs truth.",
        "",
        "| protocol | thesis (published) | recipe here | ratio to published |",
        "|---|---|---|---|",
    ]
    for key, rec in sp.items():
        lines.append(
            f"| {key.replace('_', ' ')} | {rec['thesis_rmse']:.2f} | {_f(rec['rmse_labels'])} / "
            f"{_f(rec.get('rmse_truth'))} | {_f(rec['ratio_to_thesis'])} |"
        )
    if modes:
        lines += [
            "",
            "fibercal beside the recipe on the same test rows after each session's routine: "
            "each session met by its leave-one-session-out model (never trained on it, as a "
            "new mounting), uncalibrated or calibrated on the session's own routine as `make "
            "calibrate` does (`camera`: the Kinect's labels; `none`: only the rest physics "
            "fixes). The recipe trained on 70 % of the very session (one session) or sessions "
            "(three sessions); fibercal did not. RMSE vs labels / vs truth, deg.",
            "",
            "| protocol | recipe | " + " | ".join(f"fibercal {x}" for x in modes) + " |",
            "|---|---|" + "---|" * len(modes),
        ]
        for key, rec in sp.items():
            after = rec.get("after_routine")
            if not after:
                continue
            r, fc = after["recipe"], after["fibercal"]
            cells = [f"{_f(fc[x]['rmse_labels'])} / {_f(fc[x]['rmse_truth'])}" for x in modes]
            lines.append(
                f"| {key.replace('_', ' ')} | {_f(r['rmse_labels'])} / {_f(r['rmse_truth'])} | "
                + " | ".join(cells)
                + " |"
            )
    lines += ["", *_two_random_figures(m), ""]
    return lines


def _two_random_figures(m: dict[str, Any]) -> list[str]:
    """Why the recipe has two random-split figures: one session vs every session pooled."""
    one = m["thesis_protocols"].get("one_session")
    pooled = ((m["methods"].get("thesis") or {}).get(TOTAL) or {}).get("random")
    if not one or not pooled:
        return []
    n = len(m["sessions"])
    three = m["thesis_protocols"].get("three_sessions")
    text = (
        f"Two figures of the recipe on a random 70/30 split: {_f(one['rmse_labels'])} deg "
        f"(above, one session) is the mean over the {len(one['per'])} sessions of a recipe "
        f"trained and tested within one session, the thesis's one-session protocol "
        f"(published {one['thesis_rmse']:.2f}); {_f(pooled['labels']['rmse'])} deg (the "
        f"`{TOTAL}` table below, `thesis` row) is one recipe trained on 70 % of the rows of "
        f"all {n} sessions pooled (the run's `random` fold, fibercal's own rows) and scored "
        "on the other 30 % pooled. Pooled, one network must fit every session's mounting at "
        "once, and the sessions differ"
    )
    if three:
        text += (
            f": the thesis's three pooled sessions show the same (published "
            f"{three['thesis_rmse']:.2f}, here {_f(three['rmse_labels'])})"
        )
    lines = [text + "."]
    labels = (m.get("label_error") or {}).get(TOTAL)
    if labels:
        lines += [
            "",
            f"A recipe scored within one session is scored against labels it learnt from, so "
            f"its figure follows their error: this run's camera labels err "
            f"{_f(labels['rmse'])} deg RMS on the total against the truth, where the published "
            "figure was scored against the thesis's Kinect labels and the twin is tuned with "
            "the label-error model of `make twin-report`. `make study-recipe-labels` measures "
            "the one-session figure against the labels' error.",
        ]
    return lines


def _new_session_lines(ns: dict[str, Any]) -> list[str]:
    """The "new session" section: each held-out session after its calibration routine."""
    if not ns:
        return []
    modes = _modes({mode: 1 for by_mode in ns.values() for mode in by_mode})
    lines = [
        "## New session: after the calibration routine (held-out sessions)",
        "",
        "Each leave-one-session-out fold's model on its unseen session, on the rows after the "
        "routine: as deployed, and calibrated on the routine with the camera's labels or with "
        "what physics fixes alone (`none`), the prior taken from the other sessions. "
        "RMSE vs truth (the target's unit) / 95 % coverage, pooled over the sessions' rows.",
        "",
        "| target | " + " | ".join(modes) + " |",
        "|---|" + "---|" * len(modes),
    ]
    for target, by_mode in ns.items():
        cells = [
            f"{_f(by_mode[k]['rmse_truth'])} / {_f(by_mode[k]['coverage'])}"
            if k in by_mode else "-"
            for k in modes
        ]  # fmt: skip
        lines.append(f"| {target}{_u(target)} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _touch_lines(touch: dict[str, Any]) -> list[str]:
    """The "calibration by touch" section: every mode on the unseen sessions with a touch
    recording of their mounting, and where touch leaves a target worse than uncalibrated."""
    if not touch:
        return []
    from pipeline.evaluate.touch import MODES

    sessions = touch.get("sessions", [])
    lines = [
        "## Calibration by touch (held-out sessions, no camera)",
        "",
        "Each leave-one-session-out fold's networks as export writes them, calibrated on a "
        "touch routine recorded again on the unseen session's mounting (the stage's pad at "
        "each posture, `protocol.touch=true`), beside the same networks uncalibrated, after "
        "the session's own routine with `none` and with the camera's labels; scored on the "
        "session's rows after its own routine. RMSE vs truth (the target's unit) / 95 % "
        f"coverage / share flagged valid, pooled over {len(sessions)} sessions "
        f"({', '.join(sessions) or 'none'}).",
        "",
    ]
    targets = touch.get("targets") or {}
    if targets:
        lines += ["| target | " + " | ".join(MODES) + " |", "|---|" + "---|" * len(MODES)]
        for target, by_mode in targets.items():
            cells = [
                f"{_f(by_mode[k]['rmse_truth'])} / {_f(by_mode[k]['coverage'])} / "
                f"{_f(by_mode[k]['valid'], 3)}" if k in by_mode else "-"
                for k in MODES
            ]  # fmt: skip
            lines.append(f"| {target}{_u(target)} | " + " | ".join(cells) + " |")
        lines.append("")
        for target, by_mode in targets.items():
            mine, uncal = by_mode.get("touch", {}), by_mode.get("uncalibrated", {})
            r, u = mine.get("rmse_truth"), uncal.get("rmse_truth")
            if r is not None and u is not None and r > u:
                lines.append(
                    f"- Touch leaves {target} worse than uncalibrated: {_f(r)} against "
                    f'{_f(u)}{_u(target)} (why: docs/session_calibration.md, "What the '
                    'touches identify, and what is left").'
                )
        for session, mount in (touch.get("mountings") or {}).items():
            lines.append(
                f"- {session}: the touches found the mounting's offset along the pad's axis "
                f"{_f(mount['offset_mm'], 3)} mm (sd {_f(mount['offset_sd_mm'], 3)} mm), "
                f"contacts at {', '.join(_f(c) for c in mount['contacts_mm'])} mm."
            )
    for session, why in (touch.get("refused") or {}).items():
        lines.append(f"- {session}: refused, not scored: {why}")
    return [*lines, ""]


def none_repeats(rl: dict[str, Any]) -> bool:
    """Whether every target's ``none`` figures print the same at every routine length."""
    seen = False
    for by_mode in rl["targets"].values():
        figs = list((by_mode.get("none") or {}).values())
        if len(figs) < 2:
            continue
        seen = True
        shown = {(_f(f["rmse_truth"]), _f(f["coverage"])) for f in figs}
        if len(shown) > 1:
            return False
    return seen


def _routine_length_lines(rl: dict[str, Any]) -> list[str]:
    """Error against the routine's length: the same mountings after routines of each length."""
    if not rl:
        return []
    from rig.estimator.session_calibration import ROUTINE_REST_S

    targets = list(rl["targets"])
    once = none_repeats(rl)
    modes = [
        x for x in _modes({k: 1 for t in rl["targets"].values() for k in t}) if x != "uncalibrated"
    ]
    lines = [
        "### Against the routine's length",
        "",
        f"The mounting{'s' if len(rl['sessions']) > 1 else ''} of {', '.join(rl['sessions'])} "
        "recorded again with only the routine, "
        "once per length; each routine calibrates the session's fold model and is scored on "
        "the session's rows after its own routine (one length is that routine). "
        "RMSE vs truth / 95 % coverage (`routine_length.png`).",
        "",
    ]
    if once:
        spread = (
            max(
                by_mode.get("none", {}).get("rmse_truth", 0.0)
                for by_mode in (rl.get("spread_over_lengths") or {}).values()
            )
            if rl.get("spread_over_lengths")
            else 0.0
        )
        lines += [
            f"`none` is shown once: it reads no label, only the routine's first "
            f"{ROUTINE_REST_S:g} s rest (the one pose physics fixes), which every length "
            "shares on the same mounting, so the length does not change it (its RMSE moves "
            f"by at most {spread:.4f} in its target's unit over the lengths: the rest's own "
            "readings).",
            "",
        ]
    lines += [
        "| routine (s) | labels | " + " | ".join(f"{t}{_u(t)}" for t in targets) + " |",
        "|---|---|" + "---|" * len(targets),
    ]
    rows = [(f"{x:g}", mode) for x in rl["lengths_s"] for mode in modes]
    if once:  # the shortest length's none, after every length of the others
        rows = [r for r in rows if r[1] != "none"] + [(f"{rl['lengths_s'][0]:g}", "none")]
    for key, mode in rows:
        cells = []
        for target in targets:
            fig = rl["targets"][target].get(mode, {}).get(key)
            cells.append(f"{_f(fig['rmse_truth'])} / {_f(fig['coverage'])}" if fig else "-")
        label = "any" if mode == "none" and once else key
        lines.append(f"| {label} | {mode} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _target_lines(m: dict[str, Any], target: str) -> list[str]:
    u = unit_of(target)
    lines = [
        f"## {target}",
        "",
        f"RMSE in {u}; the random split's test rows pooled, the unseen rows pooled over every "
        "leave-one-session-out fold (before any routine).",
        "",
        "| method | random vs labels | random vs truth | unseen vs labels | unseen vs truth "
        "| R (unseen, truth) | 95 % cover (unseen) |",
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
    return [*lines, ""]


def render_markdown(m: dict[str, Any]) -> str:
    """The report: checks, losses, thesis protocols, model vs baselines, new session, labels'
    own error, baselines, figures; every figure from ``m``."""
    lines = [f"# Evaluation of run `{m['run']}`", "", f"Sessions: {', '.join(m['sessions'])}.", ""]
    lines += _checks_lines(m)
    lines += _losses_lines(m)
    lines += _thesis_lines(m)
    for target in m["targets"]:
        lines += _target_lines(m, target)
    lines += _new_session_lines(m.get("new_session") or {})
    lines += _routine_length_lines(m.get("routine_length") or {})
    lines += _touch_lines(m.get("touch") or {})
    lines += [
        "## Camera labels against the truth (the floor of any figure vs labels)",
        "",
        "| angle | RMSE (deg) | median abs error (deg) | max (deg) |",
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


def summary_lines(m: dict[str, Any]) -> list[str]:
    """The checks, a line each with every cell's figure, goal and verdict."""
    lines = []
    for key, c in m["checks"].items():
        cells = "; ".join(
            f"{cell['name']} {_f(cell['value'])}"
            f"{' ' + cell['unit'] if cell['unit'] and cell['value'] is not None else ''} "
            f"(goal {cell['goal']}{' ' + cell['unit'] if cell['unit'] else ''}) "
            f"{_verdict(cell['met']).strip('*')}"
            for cell in c["cells"]
        )
        state = _verdict(c["met"]).strip("*")
        lines.append(f"  check {key}: " + (f"{state}: {cells}" if cells else c.get("note", state)))
    return lines


def format_summary(m: dict[str, Any]) -> str:
    """A few lines for the terminal: the thesis recipe, the checks, how often fibercal loses."""
    lines = [f"evaluate {m['run']} -> {m.get('out_dir', '')} in {m['timing_s']['evaluate']} s"]
    for key, rec in m["thesis_protocols"].items():
        lines.append(
            f"  thesis recipe {key}: {rec['rmse_labels']:.2f} deg vs labels "
            f"(thesis {rec['thesis_rmse']}, ratio {rec['ratio_to_thesis']:.2f})"
        )
    lines += summary_lines(m)
    n = len(m.get("losses") or [])
    if n:
        lines.append(
            f"  fibercal loses to another method in {n} cells (report: Where fibercal loses)"
        )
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
