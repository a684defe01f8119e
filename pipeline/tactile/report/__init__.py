"""``make tactile-report``: stick / pre-slip / slip detection scored on the twin (reports/tactile/).

Runs the loading-machine test of ch. I 3 (``configs/tactile/stickslip.yaml``, overridden as
``tactile.stickslip.<key>=...``) for every material x indenter x initial normal force, labels
every board sample with :class:`rig.controllers.grasp.stickslip.PhaseClassifier` and with the
derivative-threshold baseline, fits the thresholds on training cases and scores them on held-out
ones (:mod:`.heldout`), and writes ``metrics.json``, ``heldout.json``, ``phase_features.png``
and ``tactile_report.md``. See docs/controllers.md (stick / pre-slip / slip).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from omegaconf import DictConfig

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # after choosing the headless backend

from pipeline.config import CONFIG_DIR, Config, ConfigError, validate_config
from pipeline.tactile.report.heldout import (
    HeldOut,
    best_point,
    evaluate,
    feature_overlap,
    leave_one_out,
)
from pipeline.tactile.settings import StickSlipSettings, check_against_pad, read_settings
from rig.config import TactileConfig
from rig.controllers.grasp.stickslip import (
    DerivativeBaseline,
    PhaseClassifier,
    classify,
    score_phases,
)
from rig.grasp_model import PHASES, SLIP, StickSlipRecord
from rig.twin.stickslip import StickSlipTest, simulate_stick_slip

TEST_YAML = Path(CONFIG_DIR) / "tactile" / "stickslip.yaml"
#: Keys of metrics.json (and of its "baseline" block).
METRIC_KEYS = ("phases", "latency_ms", "false_alarms_per_min")
#: The goal for every phase on held-out cases: precision and recall at least this.
HELD_OUT_GOAL = 0.85


def load_test(path: Path | str = TEST_YAML) -> tuple[StickSlipTest, dict[str, Any]]:
    """The test settings and its case grid from one file without Hydra (errors name the file)."""
    settings: StickSlipSettings = read_settings(StickSlipSettings, path)
    return settings.test(), settings.grid()


def run_cases(
    tac: TactileConfig, test: StickSlipTest, grid: dict[str, Any], seed: int
) -> list[tuple[str, str, float, StickSlipRecord]]:
    """Every material x indenter x force, each with its own noise seed."""
    out = []
    i = 0
    for material in grid["materials"]:
        pad = tac.with_material(material)
        for indenter, mu in grid["indenters"].items():
            for force in grid["normal_forces_n"]:
                rec = simulate_stick_slip(
                    pad, test, mu["mu_static"], mu["mu_coulomb"], float(force), seed * 1000 + i
                )
                out.append((material, indenter, float(force), rec))
                i += 1
    return out


def score_all(
    tac: TactileConfig, cases: list[tuple[str, str, float, StickSlipRecord]], grid: dict[str, Any]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(classifier score, baseline score)`` over all cases (full :func:`score_phases` output)."""
    recs = [c[3] for c in cases]
    pads = [tac.with_material(c[0]) for c in cases]
    ours = [classify(r, PhaseClassifier(p)) for r, p in zip(recs, pads, strict=True)]
    base = [classify(r, DerivativeBaseline(p)) for r, p in zip(recs, pads, strict=True)]
    args = (grid["match_window_s"], grid["label_tolerance_s"])
    return score_phases(recs, ours, *args), score_phases(recs, base, *args)


def metrics_json(ours: dict[str, Any], base: dict[str, Any]) -> dict[str, Any]:
    """Exactly the keys of ``metrics.json``."""
    return {**{k: ours[k] for k in METRIC_KEYS}, "baseline": {k: base[k] for k in METRIC_KEYS}}


def write_report(
    tac: TactileConfig, seed: int, out: Path, settings: StickSlipSettings | None = None
) -> dict[str, Any]:
    """Run, score, write ``metrics.json`` and ``tactile_report.md``; return the metrics.

    ``settings``: the composed ``tactile.stickslip``; ``None`` reads the shipped file.
    """
    if settings is None:
        settings = read_settings(StickSlipSettings, TEST_YAML)
    test, grid = settings.test(), settings.grid()
    cases = run_cases(tac, test, grid, seed)
    ours, base = score_all(tac, cases, grid)
    metrics = metrics_json(ours, base)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    lines = [
        f"# Stick / pre-slip / slip on the twin (seed {seed})",
        "",
        f"{len(cases)} cases of `configs/tactile/stickslip.yaml` (materials x indenters x "
        "normal forces); labels from the intensity alone, scored against the twin's truth "
        f"(tolerance {grid['label_tolerance_s']} s). Figures: `metrics.json`.",
        "",
        "The rig's thresholds (`rig.tactile.classifier`, which the bottle loop runs with its "
        "1 s window) on all cases, and the baseline: context, not the held-out score.",
        "",
        "| | "
        + " | ".join(f"{p} precision | {p} recall" for p in PHASES)
        + " | latency ms | false alarms / min | slips found |",
        "|---" * (2 * len(PHASES) + 4) + "|",
    ]
    for name, sc in (
        ("classifier, rig thresholds", ours),
        ("baseline: abs(dI/dt) > threshold", base),
    ):
        cells = [
            f"{sc['phases'][p]['precision']:.3f} | {sc['phases'][p]['recall']:.3f}" for p in PHASES
        ]
        lat = "-" if sc["latency_ms"] is None else f"{sc['latency_ms']:.0f}"
        lines.append(
            f"| {name} | " + " | ".join(cells) + f" | {lat} | {sc['false_alarms_per_min']:.2f}"
            f" | {sc['slips_found']} of {sc['slips_true']} |"
        )
    points, counts, labels = evaluate(tac, cases, grid["threshold_grid"], grid["label_tolerance_s"])
    schemes = leave_one_out(points, counts, labels, cases)
    every = best_point(counts, np.ones(len(cases), dtype=bool))
    overlap = feature_overlap(tac, cases, points[every])
    plot_features(overlap["values"], out / "phase_features.png")
    (out / "heldout.json").write_text(
        json.dumps(heldout_json(schemes, points[every], overlap, len(points)), indent=2) + "\n"
    )
    lines += [
        "",
        *heldout_lines(schemes, points[every], overlap, len(points)),
        "",
        "## Cases: one breakaway each (Fig. 6a, steps 4-6)",
        "",
        "| material | indenter | F0 N | stick / pre-slip / slip samples | breakaways | "
        "breakaway at s | normal force after it, min N |",
        "|---|---|---|---|---|---|---|",
    ]
    for material, indenter, force, rec in cases:
        ph = np.bincount(rec.truth, minlength=len(PHASES))
        on = np.flatnonzero((rec.truth[1:] == SLIP) & (rec.truth[:-1] != SLIP)) + 1
        f_n = rec.normal_force_n
        f_min = float(np.min(f_n[on[0] :])) if on.size and f_n is not None else float("nan")
        at = f"{rec.t_s[on[0]]:.2f}" if on.size else "-"
        lines.append(
            f"| {material} | {indenter} | {force:g} | {' / '.join(map(str, ph))} | {on.size} | "
            f"{at} | {f_min:.3f} |"
        )
    (out / "tactile_report.md").write_text("\n".join(lines) + "\n")
    metrics["held_out"] = {h.scheme: h.pooled for h in schemes}
    return metrics


def heldout_json(
    schemes: list[HeldOut], every: Any, overlap: dict[str, Any], n_points: int
) -> dict[str, Any]:
    """``heldout.json``'s content."""
    return {
        "goal": HELD_OUT_GOAL,
        "grid_points": n_points,
        "schemes": {
            h.scheme: {
                "pooled": h.pooled,
                "met": _met(h.pooled),
                "folds": h.folds,
                "confusion": {
                    "rows_truth_cols_prediction": list(PHASES),
                    "samples": h.confusion.tolist(),
                },
            }
            for h in schemes
        },
        "fitted_on_all_cases": dataclasses.asdict(every),
        "feature_overlap": {"quantiles": overlap["quantiles"], "inside": overlap["inside"]},
    }


def _met(pr: dict[str, dict[str, float]]) -> bool:
    return all(v >= HELD_OUT_GOAL for p in PHASES for v in pr[p].values())


def heldout_lines(
    schemes: list[HeldOut], every: Any, overlap: dict[str, Any], n_points: int
) -> list[str]:
    """The held-out section of ``tactile_report.md``."""
    lines = [
        "## Held out: thresholds fitted on training cases, scored on the case left out",
        "",
        f"Each fold picks, among {n_points} threshold sets (`threshold_grid` of "
        "`configs/tactile/stickslip.yaml`), the one whose training cases score best (the "
        "worst of the six precisions and recalls, then their mean), and scores it on the "
        f"held-out cases only. Goal: precision and recall >= {HELD_OUT_GOAL} for every phase.",
        "",
        "| left out | " + " | ".join(f"{p} precision | {p} recall" for p in PHASES) + " | goal |",
        "|---" * (2 * len(PHASES) + 2) + "|",
    ]
    for h in schemes:
        cells = " | ".join(
            f"{h.pooled[p]['precision']:.3f} | {h.pooled[p]['recall']:.3f}" for p in PHASES
        )
        lines.append(f"| one {h.scheme} | {cells} | {'met' if _met(h.pooled) else 'NOT met'} |")
    lines += [
        "",
        "Per fold (held-out value: the thresholds its training cases chose, then its held-out "
        "scores; window s, floor 1/s, fractions of the stick rate):",
        "",
        "| scheme | held out | window s | pre-slip fraction | slip rise fraction | "
        "slip exit fraction | floor 1/s | worst held-out precision or recall |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for h in schemes:
        for f in h.folds:
            t = f["thresholds"]
            worst = min(v for p in PHASES for v in f["held_out_scores"][p].values())
            lines.append(
                f"| {h.scheme} | {f['held_out']} | {t['slope_window_s']:g} | "
                f"{t['pre_slip_fraction']:g} | {t['slip_rise_fraction']:g} | "
                f"{t['slip_exit_fraction']:g} | {t['floor_per_s']:g} | {worst:.3f} |"
            )
    worst = [
        (min(v for p in PHASES for v in f["held_out_scores"][p].values()), h.scheme, f["held_out"])
        for h in schemes
        for f in h.folds
    ]
    below = [w for w in worst if w[0] < HELD_OUT_GOAL]
    lines += [
        "",
        f"The goal is judged on each scheme's pooled held-out cases; {len(below)} of "
        f"{len(worst)} single folds fall below {HELD_OUT_GOAL} on some phase"
        + (" (" + ", ".join(f"{s} {v}: {w:.3f}" for w, s, v in below) + ")." if below else "."),
    ]
    lines += [
        "",
        "Confusion (samples, pooled over the held-out cases; rows truth, columns "
        "prediction, no lag allowed):",
        "",
    ]
    for h in schemes:
        lines += [
            f"one {h.scheme} out:",
            "",
            "| truth \\ predicted | " + " | ".join(PHASES) + " |",
            "|---" * (len(PHASES) + 1) + "|",
        ]
        lines += [
            f"| {PHASES[i]} | " + " | ".join(str(int(v)) for v in row) + " |"
            for i, row in enumerate(h.confusion)
        ]
        lines.append("")
    q = overlap["quantiles"]
    lines += [
        "Where the phases overlap: the classifier's feature, the intensity slope over the "
        "stick rate's magnitude (1, dimensionless; thresholds fitted on all cases: "
        + ", ".join(f"{k} {v:g}" for k, v in dataclasses.asdict(every).items())
        + "), by true phase (`phase_features.png`):",
        "",
        "| true phase | 5 % | 25 % | median | 75 % | 95 % | share inside stick's 10-90 % | "
        "inside pre-slip's | inside slip's |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for p in PHASES:
        if not q[p]:
            continue
        inside = overlap["inside"][p]
        cells = " | ".join("-" if o == p else f"{inside.get(o, float('nan')):.2f}" for o in PHASES)
        lines.append(
            f"| {p} | "
            + " | ".join(f"{q[p][k]:.2f}" for k in ("5", "25", "50", "75", "95"))
            + f" | {cells} |"
        )
    lines += [
        "",
        "A sample of one phase whose feature sits inside another's range is one no threshold "
        "on this feature can place; the pad's 53 ms lag moves every onset's first samples into "
        "the phase before.",
    ]
    return lines


def plot_features(values: dict[str, np.ndarray], path: Path) -> None:
    """The classifier's feature by true phase, as shares of each phase's samples."""
    fig, ax = plt.subplots(figsize=(7.0, 3.5))
    bins = np.linspace(-2.0, 2.0, 81)
    for p in PHASES:
        v = values[p]
        if v.size:
            w = np.full(v.size, 100.0 / v.size)
            ax.hist(np.clip(v, bins[0], bins[-1]), bins=bins, weights=w, histtype="step", label=p)
    ax.set_xlabel("intensity slope / stick rate magnitude (1; clipped to +-2)")
    ax.set_ylabel("samples of the phase (%)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _out_dir(typed: Config) -> Path:
    return Path(typed.paths.reports) / "tactile"


def run(cfg: DictConfig | Config) -> dict[str, Any]:
    """Write ``reports/tactile/``; return the metrics (``metrics.json``'s keys), the held-out
    scores per scheme and ``out_dir``."""
    typed = validate_config(cfg)
    if typed.rig.tactile is None:
        raise ConfigError("rig.tactile: missing from the rig config (configs/rig/common.yaml)")
    assert typed.tactile is not None  # composed from configs/tactile/stickslip.yaml
    check_against_pad(typed.tactile, typed.rig.tactile)
    out = _out_dir(typed)
    metrics = write_report(typed.rig.tactile, typed.rig.seed, out, typed.tactile.stickslip)
    return {"out_dir": str(out), **metrics}


def needs_run(cfg: DictConfig | Config) -> bool:
    """Whether ``reports/tactile/tactile_report.md`` is missing (the report has no inputs)."""
    return not (_out_dir(validate_config(cfg)) / "tactile_report.md").is_file()


def format_summary(summary: dict[str, Any]) -> str:
    """Per-phase precision and recall of the classifier, the baseline and each held-out scheme."""
    lines = []
    for name, sc in (("classifier", summary), ("baseline", summary["baseline"])):
        ph = ", ".join(
            f"{p} P {sc['phases'][p]['precision']:.2f} R {sc['phases'][p]['recall']:.2f}"
            for p in PHASES
        )
        lat = "-" if sc["latency_ms"] is None else f"{sc['latency_ms']:.0f}"
        lines.append(
            f"{name}: {ph}; latency {lat} ms; {sc['false_alarms_per_min']:.2f} false alarms/min"
        )
    for scheme, pr in summary["held_out"].items():
        ph = ", ".join(f"{p} P {pr[p]['precision']:.2f} R {pr[p]['recall']:.2f}" for p in PHASES)
        lines.append(f"held out, one {scheme} left out: {ph} ({'met' if _met(pr) else 'NOT met'})")
    lines.append(
        f"wrote {summary['out_dir']}/metrics.json, heldout.json, tactile_report.md, a plot"
    )
    return "\n".join(lines)
