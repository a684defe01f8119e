"""``make grasp-report``: anti-slip grasping against the thesis, in ``reports/grasp/``.

Runs MRAC, slip compensation and no control on the Table 3 simulation and on the bottle
(:mod:`.runs`: ``configs/controller/grasp_*.yaml``, ``controller=grasp_mrac
controller.params.<key>=...`` overriding one file's params, all checked before the first run),
and the robustness study on objects of other friction and weight (:mod:`.robustness`); writes
``metrics.json``, ``robustness.json``, ``fig13_table3.png``, ``fig16_17_bottle.png`` and
``grasp_report.md`` (the thesis's figure | twin's value | met or NOT met).
See docs/controllers.md (anti-slip grasping) and docs/results.md.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypedDict

import matplotlib
import numpy as np
from omegaconf import DictConfig

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # after choosing the headless backend

from pipeline.config import Config, ControllerConfig, validate_config
from pipeline.grasp_report.robustness import (
    THESIS_RATE_BAND_MM_S,
    Robustness,
    robust_counts,
    robustness_lines,
    robustness_table,
    run_robustness,
)
from pipeline.grasp_report.runs import (
    CONTROLLERS,
    SCENARIOS,
    Runs,
    check_all,
    load_controller_params,
    run_all,
)
from rig.config import RigConfig
from rig.controllers.safety import ControlRun

#: The figures each run reports in ``metrics.json``.
METRIC_KEYS = ("tracking_rmse_mm", "slip_mm", "drop_time_s")
#: The thesis's settling time of the Table 3 simulation is "around 3 s"; read as 2-4.5 s.
THESIS_SETTLE_S = (2.0, 4.5)
#: Without control the thesis's bottle dropped "in approximately 20 seconds"; read as 18-22 s.
THESIS_DROP_S = (18.0, 22.0)
#: Fig. 8 (ch. I 3, slip compensation on the bottle): the intensity level held within 0.1 V,
#: the error between successive readings within 0.05 V.
THESIS_FIG8_LEVEL_V = 0.1
THESIS_FIG8_ERROR_V = 0.05
COLOURS = {"mrac": "tab:blue", "slip": "tab:orange", "none": "goldenrod"}


class GraspReportSummary(TypedDict):
    """Where the report went and every claim it judged (``Row`` as a dict)."""

    out_dir: str
    rows: list[dict[str, Any]]


REPORT = "grasp_report.md"


@dataclass
class Row:
    """One claim of ``grasp_report.md``: the thesis's figure, the twin's value, met?"""

    figure: str
    seed: str
    twin: str
    ok: bool


def metrics_table(runs: Runs) -> dict[str, dict[str, dict[str, float | None]]]:
    """``metrics.json``'s content: NaN (not dropped, no figure) becomes ``None``."""

    def _num(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    return {
        sc: {c: {k: _num(runs[sc][c].metrics[k]) for k in METRIC_KEYS} for c in CONTROLLERS}
        for sc in SCENARIOS
    }


def rows_from_runs(runs: Runs, study: Robustness | None = None) -> list[Row]:
    """The thesis's claims, and what separates each controller from none, with whether it holds
    (the robustness row only when ``study`` is given)."""
    t3 = runs["table3"]["mrac"].metrics
    t3_none, t3_slip = runs["table3"]["none"].metrics, runs["table3"]["slip"].metrics
    mrac, slip, none = (runs["bottle"][c].metrics for c in ("mrac", "slip", "none"))
    lo, hi = THESIS_SETTLE_S
    band = THESIS_RATE_BAND_MM_S

    def _drop(m: dict[str, float]) -> str:
        return f"dropped at {m['drop_time_s']:.1f} s" if m["dropped"] else "held"

    rows = [
        Row(
            "Fig. 13: slip rate reaches zero",
            "around 3 s",
            f"{t3['settle_time_s']:.2f} s (x' within +-{t3['slip_rate_tol_mm_s']:g} mm/s); "
            f"no control: {t3_none['settle_time_s']:.2f} s (the plant is stable on its own)",
            lo <= t3["settle_time_s"] <= hi,
        ),
        Row(
            "Fig. 13: x tracks x_m",
            "at the same time",
            f"max abs(x - x_m) after settling "
            f"{t3['tracking_max_abs_after_settle_mm'] * 1e3:.2f} um, RMSE "
            f"{t3['tracking_rmse_mm'] * 1e3:.1f} um; "
            f"no control {t3_none['tracking_rmse_mm'] * 1e3:.0f} um",
            t3["tracking_max_abs_after_settle_mm"] < 0.01
            and t3["tracking_rmse_mm"] < 0.1 * t3_none["tracking_rmse_mm"],
        ),
        Row(
            "Table 3: slip compensation slips less than none",
            "closes by the slip it sees (ch. I 3)",
            f"slip beyond x(0) {t3_slip['slip_mm']:.3f} mm, none {t3_none['slip_mm']:.3f} mm",
            t3_slip["slip_mm"] < 0.5 * t3_none["slip_mm"],
        ),
        Row(
            "Bottle: MRAC's object tracks the reference, none's runs away",
            "(ch. II 5: the system follows the reference model)",
            f"true-slip tracking RMSE {mrac['tracking_rmse_mm']:.3f} mm, none "
            f"{none['tracking_rmse_mm']:.3f} mm",
            mrac["tracking_rmse_mm"] < 0.25 * none["tracking_rmse_mm"],
        ),
        Row(
            "Fig. 17: MRAC slip rate after the first impact",
            f"within +-{band} mm/s",
            f"max {mrac['max_abs_slip_rate_after_impact_mm_s']:.3f} mm/s, {_drop(mrac)}",
            mrac["max_abs_slip_rate_after_impact_mm_s"] <= band and not mrac["dropped"],
        ),
        Row(
            "Fig. 16: no control",
            f"slips until dropped, ~20 s ({THESIS_DROP_S[0]:g}-{THESIS_DROP_S[1]:g} s)",
            f"{_drop(none)} at {none['final_mass_kg'] * 1e3:.0f} g, slip {none['slip_mm']:.1f} mm",
            bool(none["dropped"]) and THESIS_DROP_S[0] <= none["drop_time_s"] <= THESIS_DROP_S[1],
        ),
        Row(
            "Figs. 16-17: slip compensation",
            "holds the bottle; slips more than MRAC",
            f"max rate {slip['max_abs_slip_rate_after_impact_mm_s']:.3f} mm/s, slip "
            f"{slip['slip_mm']:.2f} mm (MRAC {mrac['slip_mm']:.2f}, none "
            f"{none['slip_mm']:.1f}), {_drop(slip)}",
            mrac["slip_mm"] < slip["slip_mm"] < 0.2 * none["slip_mm"] and not slip["dropped"],
        ),
        Row(
            "Fig. 8a: slip compensation holds the intensity level",
            f"within {THESIS_FIG8_LEVEL_V:g} V",
            f"range {slip['feedback_level_range_v']:.3f} V of the 6 Hz averaged intensity after "
            f"the first impact (MRAC {mrac['feedback_level_range_v']:.3f} V)",
            slip["feedback_level_range_v"] <= THESIS_FIG8_LEVEL_V,
        ),
        Row(
            "Fig. 8a: its error (successive readings' difference)",
            f"within {THESIS_FIG8_ERROR_V:g} V",
            f"max {slip['feedback_step_error_max_v']:.4f} V after the first impact",
            slip["feedback_step_error_max_v"] <= THESIS_FIG8_ERROR_V,
        ),
    ]
    if study is not None:
        n = robust_counts(study)
        cases = len(study)
        held = {v: sum(not by[v]["dropped"] for by in study.values()) for v in ("mrac", "slip")}
        rows.append(
            Row(
                "Ch. II 5: MRAC more robust than compensation as weight is added",
                f"velocity near zero (+-{band} mm/s) and held, on objects it is not told about",
                f"held in the band on {n['mrac']} of {cases} objects (held {held['mrac']}), "
                f"compensation {n['slip']} (held {held['slip']})",
                n["mrac"] > n["slip"],
            )
        )
    return rows


def plot_table3(run: ControlRun, path: Path) -> None:
    """The thesis's Fig. 13 on the twin."""
    tr, t = run.traces, run.t_s
    fig, ax = plt.subplots(3, 1, figsize=(7.0, 7.0), sharex=True)
    ax[0].plot(t, tr["x_mm"], label="x (slip)")
    ax[0].plot(t, tr["x_m_mm"], "--", color="0.3", label="x_m (reference)")
    ax[0].set_ylabel("x (mm)")
    ax[1].plot(t, tr["slip_rate_mm_s"], label="x' (slip rate)")
    tol = run.metrics["slip_rate_tol_mm_s"]
    ax[1].axhspan(-tol, tol, color="tab:green", alpha=0.2, label=f"|x'| < {tol:g} mm/s")
    settle = run.metrics["settle_time_s"]
    if math.isfinite(settle):
        for a in ax:
            a.axvline(settle, color="tab:green", lw=0.8)
    ax[1].set_ylabel("x' (mm/s)")
    ax[2].plot(t, tr["theta_hat_mm"], label="Theta_hat")
    ax[2].axhline(run.metrics["theta_true_mm"], ls="--", color="0.3", label="Theta (plant)")
    ax[2].set_ylabel("Theta (mm)")
    ax[2].set_xlabel("t (s)")
    for a in ax:
        a.legend(fontsize=8, loc="best")
        a.grid(alpha=0.3)
    fig.suptitle(f"Table 3 MRAC simulation: slip rate settles at {settle:.2f} s", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_bottle(runs: dict[str, ControlRun], path: Path) -> None:
    """The thesis's Figs. 16-17 on the twin: the three controllers on one time axis."""
    fig, ax = plt.subplots(5, 1, figsize=(8.0, 12.0), sharex=True)
    band = THESIS_RATE_BAND_MM_S
    ax[1].axhspan(-band, band, color="tab:green", alpha=0.15, label=f"+-{band} mm/s (seed)")
    for name in ("none", "slip", "mrac"):  # MRAC drawn last, on top
        run = runs[name]
        tr, t, c = run.traces, run.t_s, COLOURS[name]
        label = name
        if run.metrics["dropped"]:
            label += f" (dropped at {run.metrics['drop_time_s']:.1f} s)"
        ax[0].plot(t, tr["slip_mm"], color=c, label=label)
        ax[1].plot(t, tr["slip_rate_mm_s"], color=c, label=label)
        ax[2].plot(t, tr["sensor_slip_rate_mm_s"], color=c, lw=0.8, label=label)
        ax[3].plot(t, tr["distance_mm"], color=c, label=label)
        ax[4].plot(t, tr["mass_kg"], color=c, label=label)
    ax[0].set_ylim(0.0, 5.0)
    ax[0].set_ylabel("slip mm\n(true)")
    ax[1].set_ylim(-4 * band, 4 * band)
    ax[1].set_ylabel("slip rate mm/s\n(true)")
    ax[2].set_ylim(-4 * band, 4 * band)
    ax[2].set_ylabel("slip rate mm/s\n(pad, per step)")
    ax[3].set_ylabel("jaw distance mm\n(commanded at 6 Hz)")
    ax[4].set_ylabel("bottle mass (kg)")
    ax[4].set_xlabel("t (s)")
    sc = load_controller_params("grasp_mrac")["bottle"]
    t_imp = sc["pour_start_s"] + sc["impact_duration_s"]
    for a in ax:
        a.axvspan(sc["pour_start_s"], t_imp + sc["impact_settle_s"], color="0.85", alpha=0.6)
        a.legend(fontsize=7, loc="upper left")
        a.grid(alpha=0.3)
    fig.suptitle("Bottle on the twin (grey: the first impact, excluded from the band)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(
    rig_cfg: RigConfig,
    seed: int,
    out: Path,
    runs: Runs | None = None,
    chosen: ControllerConfig | None = None,
    study: Robustness | None = None,
) -> list[Row]:
    """Run everything (or take ``runs`` and ``study`` already made on ``rig_cfg`` and
    ``seed``), write the plots, ``metrics.json``, ``robustness.json`` and
    ``grasp_report.md``; return the rows."""
    runs = run_all(rig_cfg, seed, chosen) if runs is None else runs
    study = run_robustness(rig_cfg, seed, chosen=chosen) if study is None else study
    out.mkdir(parents=True, exist_ok=True)
    table = metrics_table(runs)
    (out / "metrics.json").write_text(json.dumps(table, indent=2) + "\n")
    (out / "robustness.json").write_text(json.dumps(robustness_table(study), indent=2) + "\n")
    plot_table3(runs["table3"]["mrac"], out / "fig13_table3.png")
    plot_bottle(runs["bottle"], out / "fig16_17_bottle.png")
    rows = rows_from_runs(runs, study)

    def _cell(v: float | None, fmt: str) -> str:
        return "held" if v is None else format(v, fmt)

    lines = [
        f"# Anti-slip grasping on the twin (seed {seed})",
        "",
        "Runs: `configs/controller/grasp_table3.yaml` (controller none / slip / mrac) and "
        "`grasp_{none,slip,mrac}.yaml` (the bottle). Plots: `fig13_table3.png`, "
        "`fig16_17_bottle.png`. Figures: `metrics.json`.",
        "",
        "| scenario | controller | tracking RMSE mm | slip mm | drop time s |",
        "|---|---|---|---|---|",
    ]
    for sc in SCENARIOS:
        for c in CONTROLLERS:
            m = table[sc][c]
            lines.append(
                f"| {sc} | {c} | {_cell(m['tracking_rmse_mm'], '.4f')} | "
                f"{_cell(m['slip_mm'], '.3f')} | {_cell(m['drop_time_s'], '.1f')} |"
            )
    lines += ["", "| figure | thesis | twin | goal |", "|---|---|---|---|"]
    lines += [
        f"| {r.figure} | {r.seed} | {r.twin} | {'met' if r.ok else 'NOT met'} |" for r in rows
    ]
    lines += ["", *fig8_notes(runs, rig_cfg), "", *robustness_lines(study, chosen)]
    (out / "grasp_report.md").write_text("\n".join(lines) + "\n")
    return rows


def fig8_notes(runs: Runs, rig_cfg: RigConfig) -> list[str]:
    """How Fig. 8's volts are read, and why the level moves on the twin (measured)."""
    tac = rig_cfg.tactile
    assert tac is not None
    slip = runs["bottle"]["slip"]
    fb = slip.traces["feedback_ratio"]
    ok = np.isfinite(fb)
    mass = slip.traces["mass_kg"][ok]
    z = slip.traces["pad_deformation_mm"][ok]
    return [
        "## Fig. 8 in volts",
        "",
        f"The twin's intensity is I/I0; volts are I/I0 x {tac.volts_per_ratio:.2f} V (the "
        f"{tac.full_scale_v:g} V full scale over `rig.tactile.saturation_ratio` "
        f"{tac.saturation_ratio:g}, assumed). Under slip compensation the pad's bristle "
        f"deflection follows the load whatever the grip: {z[0]:.3f} mm at {mass[0] * 1e3:.0f} g, "
        f"{z[-1]:.3f} mm at {mass[-1] * 1e3:.0f} g, so the averaged intensity falls from "
        f"{fb[ok][0] * tac.volts_per_ratio:.3f} V to {fb[ok][-1] * tac.volts_per_ratio:.3f} V "
        "as the bottle fills; closing the jaws adds normal force, which darkens the pad "
        "further. Where the level range misses 0.1 V, that is why: the twin's pad reads the "
        "load, not only the slip. `make study-fig8` runs the same with stiffer pads and a weaker "
        'force slope (docs/controllers.md, "Can a stiffer pad hold Fig. 8\'s level?").',
    ]


def _out_dir(typed: Config) -> Path:
    return Path(typed.paths.reports) / "grasp"


def run(
    cfg: DictConfig | Config, runs: Runs | None = None, study: Robustness | None = None
) -> GraspReportSummary:
    """Write ``reports/grasp/``; ``runs`` and ``study`` already run are reused (tests)."""
    typed = validate_config(cfg)
    check_all(typed.rig, typed.controller)  # before anything runs
    out = _out_dir(typed)
    rows = write_report(typed.rig, typed.rig.seed, out, runs, typed.controller, study)
    return {"out_dir": str(out), "rows": [dataclasses.asdict(r) for r in rows]}


def needs_run(cfg: DictConfig | Config) -> bool:
    """Whether ``reports/grasp/grasp_report.md`` is missing (the report reads no files)."""
    return not (_out_dir(validate_config(cfg)) / REPORT).is_file()


def format_summary(summary: GraspReportSummary) -> str:
    """One line per claim (``ok`` or ``NO``), then what was written."""
    lines = [
        f"{'ok ' if r['ok'] else 'NO '} {r['figure']}: {r['twin']} (seed: {r['seed']})"
        for r in summary["rows"]
    ]
    out = summary["out_dir"]
    lines.append(f"wrote {out}/metrics.json, robustness.json, {REPORT}, 2 plots")
    return "\n".join(lines)
