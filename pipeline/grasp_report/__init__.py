"""``make grasp-report``: anti-slip grasping against the thesis, in ``reports/grasp/``.

Runs MRAC, slip compensation and no control on the Table 3 simulation
(``configs/controller/grasp_table3.yaml``) and on the bottle (``grasp_mrac.yaml``,
``grasp_slip.yaml``, ``grasp_none.yaml``; ``controller=grasp_mrac controller.params.<key>=...``
overrides one file's params), every run's params checked before the first, plus a robustness
study on objects of other friction and weight; writes ``metrics.json``, ``robustness.json``,
``fig13_table3.png``, ``fig16_17_bottle.png`` and ``grasp_report.md`` (the thesis's figure |
twin's value | met or NOT met). See docs/controllers.md (anti-slip grasping) and docs/results.md.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypedDict

import matplotlib
import numpy as np
import yaml
from omegaconf import DictConfig

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # after choosing the headless backend

from pipeline.config import CONFIG_DIR, Config, ConfigError, ControllerConfig, validate_config
from rig.config import RigConfig
from rig.controllers.grasp.anti_slip import SLIP_RATE_BAND_MM_S, check_params, run_closed_loop
from rig.controllers.safety import ControlRun

#: The scenarios and controllers of ``metrics.json``.
SCENARIOS = ("table3", "bottle")
CONTROLLERS = ("none", "slip", "mrac")
#: The figures each run reports in ``metrics.json``.
METRIC_KEYS = ("tracking_rmse_mm", "slip_mm", "drop_time_s")
#: The thesis's band for the slip rate under MRAC after the first impact (ch. II 4.2), mm/s.
THESIS_RATE_BAND_MM_S = SLIP_RATE_BAND_MM_S
#: The thesis's settling time of the Table 3 simulation is "around 3 s"; read as 2-4.5 s.
THESIS_SETTLE_S = (2.0, 4.5)
#: Without control the thesis's bottle dropped "in approximately 20 seconds"; read as 18-22 s.
THESIS_DROP_S = (18.0, 22.0)
#: Fig. 8 (ch. I 3, slip compensation on the bottle): the intensity level held within 0.1 V,
#: the error between successive readings within 0.05 V.
THESIS_FIG8_LEVEL_V = 0.1
THESIS_FIG8_ERROR_V = 0.05
#: The thesis's robustness (ch. II 1: "different objects have different weights, textures";
#: ch. II 5: MRAC "more robust than the others, as the weight keeps being added, since the
#: velocity stays near zero"): objects the controllers are not told about. Both pads'
#: friction scaled (another texture; 1.0 is Table 3's mu = 1.5) and the pour's final mass
#: (another weight; the same 20 s pour, so a faster fill). 0.8 keeps the initial grasp holding
#: the empty bottle through the first impact; 0.8 kg keeps the grip MRAC needs inside the
#: 5 N squeeze window (a study choice).
ROBUST_MU_SCALES = (0.8, 1.0, 1.2)
ROBUST_FINAL_MASSES_KG = (0.5, 0.65, 0.8)
#: The controllers of the study: the two the thesis compares, and the compensation without its
#: classifier gate and at twice its gain (ablations: what the MRAC's adaptation stands in for).
ROBUST_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "mrac": ("mrac", {}),
    "slip": ("slip", {}),
    "slip, ungated": ("slip", {"gate_on_phase": False}),
    "slip, ungated, gain 2": ("slip", {"gate_on_phase": False, "gain": 2.0}),
}
COLOURS = {"mrac": "tab:blue", "slip": "tab:orange", "none": "goldenrod"}
#: Runs keyed by scenario, then controller.
Runs = dict[str, dict[str, ControlRun]]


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


def load_controller_params(name: str, config_dir: Path | str | None = None) -> dict[str, Any]:
    """The ``params:`` mapping of ``configs/controller/<name>.yaml``."""
    path = Path(config_dir or CONFIG_DIR) / "controller" / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"grasp_report: no controller config {path}")
    doc = yaml.safe_load(path.read_text()) or {}
    if not isinstance(doc.get("params"), dict):
        raise ConfigError(f"{path}: params: missing or not a mapping")
    return doc["params"]


def config_for(
    scenario: str, controller: str, chosen: ControllerConfig | None = None
) -> tuple[str, dict[str, Any]]:
    """``(config name, params)`` of one run: table3 is one file with ``controller`` set.

    ``chosen``: the composed ``controller=<name>`` with its command-line overrides, whose
    params replace that file's for its runs.
    """
    name = "grasp_table3" if scenario == "table3" else f"grasp_{controller}"
    params = (
        dict(chosen.params)
        if chosen is not None and chosen.name == name
        else load_controller_params(name)
    )
    if scenario == "table3":
        params = {**params, "controller": controller}
    return name, params


def check_all(rig_cfg: RigConfig, chosen: ControllerConfig | None = None) -> None:
    """Every run's params typed and checked against the rig, before any of them runs."""
    names = {config_for(sc, c)[0] for sc in SCENARIOS for c in CONTROLLERS}
    if chosen is not None and chosen.name not in names:
        raise ConfigError(
            f"controller={chosen.name}: the grasp report runs {', '.join(sorted(names))}; "
            "choose one of them to override its params"
        )
    for scenario in SCENARIOS:
        for controller in CONTROLLERS:
            name, params = config_for(scenario, controller, chosen)
            try:
                check_params(params, rig_cfg)
            except ConfigError as exc:  # name the file as well as the key
                raise ConfigError(f"configs/controller/{name}.yaml: {exc}") from None


def run_all(rig_cfg: RigConfig, seed: int, chosen: ControllerConfig | None = None) -> Runs:
    """Every scenario under every controller on ``rig_cfg`` with noise seed ``seed``."""
    check_all(rig_cfg, chosen)
    runs: Runs = {}
    for scenario in SCENARIOS:
        runs[scenario] = {}
        for controller in CONTROLLERS:
            _, params = config_for(scenario, controller, chosen)
            runs[scenario][controller] = run_closed_loop(params, rig_cfg, seed)
    return runs


@dataclass(frozen=True)
class RobustCase:
    """One object of the robustness study: friction scale of both pads, final mass."""

    mu_scale: float
    mass_final_kg: float


#: Study results: ``{case: {variant: the run's metrics}}``.
Robustness = dict[RobustCase, dict[str, dict[str, float]]]


def with_friction(rig_cfg: RigConfig, scale: float) -> RigConfig:
    """``rig_cfg`` with both pads' static and sliding friction times ``scale``."""
    tac, grip = rig_cfg.tactile, rig_cfg.gripper
    assert tac is not None and grip is not None

    def _scaled(c: Any) -> Any:
        return dataclasses.replace(
            c, mu_static=c.mu_static * scale, mu_coulomb=c.mu_coulomb * scale
        )

    return dataclasses.replace(
        rig_cfg,
        tactile=dataclasses.replace(tac, contact=_scaled(tac.contact)),
        gripper=dataclasses.replace(grip, finger_contact=_scaled(grip.finger_contact)),
    )


def run_robustness(
    rig_cfg: RigConfig,
    seed: int,
    cases: list[RobustCase] | None = None,
    variants: tuple[str, ...] | None = None,
    chosen: ControllerConfig | None = None,
) -> Robustness:
    """Every variant of :data:`ROBUST_VARIANTS` on every case (default: the full grid)."""
    if cases is None:
        cases = [RobustCase(m, k) for m in ROBUST_MU_SCALES for k in ROBUST_FINAL_MASSES_KG]
    out: Robustness = {}
    for case in cases:
        rig = with_friction(rig_cfg, case.mu_scale)
        out[case] = {}
        for variant in variants or tuple(ROBUST_VARIANTS):
            controller, slip_changes = ROBUST_VARIANTS[variant]
            params = copy.deepcopy(config_for("bottle", controller, chosen)[1])
            params["bottle"]["mass_final_kg"] = case.mass_final_kg
            if slip_changes:
                params["slip"].update(slip_changes)
            out[case][variant] = run_closed_loop(params, rig, seed).metrics
    return out


def robust_ok(m: dict[str, float]) -> bool:
    """The thesis's criterion on one run: held, and the slip rate within the Fig. 17 band
    after the first impact."""
    return not m["dropped"] and m["max_abs_slip_rate_after_impact_mm_s"] <= THESIS_RATE_BAND_MM_S


def robust_counts(study: Robustness) -> dict[str, int]:
    """Cases each variant passes :func:`robust_ok` on."""
    variants = {v for by in study.values() for v in by}
    return {v: sum(robust_ok(by[v]) for by in study.values() if v in by) for v in variants}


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
        "load, not only the slip.",
    ]


def robustness_table(study: Robustness) -> list[dict[str, Any]]:
    """``robustness.json``: one row per case and variant, NaN as ``None``."""
    keys = (
        "dropped",
        "drop_time_s",
        "slip_mm",
        "max_abs_slip_rate_after_impact_mm_s",
        "slip_rate_in_band_share",
        "max_grip_force_n",
    )

    def _num(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    return [
        {
            "mu_scale": case.mu_scale,
            "mass_final_kg": case.mass_final_kg,
            "variant": variant,
            "ok": robust_ok(m),
            **{k: _num(m[k]) for k in keys},
        }
        for case, by in study.items()
        for variant, m in by.items()
    ]


def robustness_lines(study: Robustness, chosen: ControllerConfig | None = None) -> list[str]:
    """The robustness study's section of ``grasp_report.md``."""
    bottle = config_for("bottle", "mrac", chosen)[1]["bottle"]
    counts = robust_counts(study)
    n = len(study)
    lines = [
        "## Robustness: objects the controllers are not told about (ch. II 1, 5)",
        "",
        f"Both pads' friction scaled (mu_s = 1.5 x scale) and the pour's final mass (same "
        f"20 s pour), {n} objects; every controller keeps its shipped settings. Criterion (the "
        f"thesis's): held, and the true slip rate within +-{THESIS_RATE_BAND_MM_S} mm/s after the "
        "first impact (Fig. 17's band). Figures: `robustness.json`.",
        "",
        "| controller | objects passed | of |",
        "|---|---|---|",
        *(f"| {v} | {counts[v]} | {n} |" for v in ROBUST_VARIANTS if v in counts),
        "",
        "| mu_s | final mass g | fill g/s | controller | held | max slip rate mm/s | "
        "in band % | slip mm | max grip N |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    max_grip = {
        v: max((by[v]["max_grip_force_n"] for by in study.values() if v in by), default=math.nan)
        for v in ("mrac", "slip")
    }
    for case, by in study.items():
        fill = 1e3 * (case.mass_final_kg - bottle["mass0_kg"]) / bottle["pour_duration_s"]
        for variant, m in by.items():
            rate = m["max_abs_slip_rate_after_impact_mm_s"]
            share = m["slip_rate_in_band_share"]
            lines.append(
                f"| {1.5 * case.mu_scale:.2f} | {case.mass_final_kg * 1e3:.0f} | {fill:.1f} | "
                f"{variant} | {'no' if m['dropped'] else 'yes'} | "
                f"{rate:.3f} | {100 * share:.0f} | {m['slip_mm']:.2f} | "
                f"{m['max_grip_force_n']:.2f} |"
            )
    lines += [
        "",
        "What produces the difference: MRAC's `Theta_hat' = -gamma_3 e` integrates the sensed "
        "creep (with `b_m = a_m`, `e` is the slip rate seen through a `1/abs(a_m)` lag), and "
        "`k_x`, `k_I` grow with it, so the grip it adds per mm of creep is learnt from the "
        "object: a heavier, faster fill or a slicker surface keeps the pad creeping, and the "
        "gains keep adapting until it stops. The compensation closes a fixed 1 mm per mm of "
        "pad deformation, and only once the classifier reports pre-slip or slip: right for the "
        "object it was set for, late and too little for one that needs more. The ablations "
        "(the compensation ungated, and at twice its gain) measure how much of that each "
        "fixed choice costs.",
        "",
        f"Where MRAC loses: it grips harder (up to {max_grip['mrac']:.2f} N against the "
        f"compensation's {max_grip['slip']:.2f} N; the squeeze window's clamp is "
        "5 N), and a compensation retuned for these objects passes "
        f"{counts.get('slip, ungated, gain 2', 0)} of {n}: MRAC's edge is reaching that "
        "without being tuned to the object, not a grip no fixed law can reach.",
    ]
    return lines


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
