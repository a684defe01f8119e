"""Anti-slip grasping against the thesis: its Fig. 13, Figs. 16-17 and a table (reports/grasp/).

``python -m pipeline.grasp_report [rig.seed=3 ...]`` (or ``make grasp-report``) runs MRAC, slip
compensation and no control on both scenarios -- the Table 3 simulation
(``configs/controller/grasp_table3.yaml`` with ``controller`` set to each) and the bottle
(``grasp_mrac.yaml``, ``grasp_slip.yaml``, ``grasp_none.yaml``; ``controller=grasp_mrac
controller.params.<key>=...`` overrides one file's params for its runs) -- every run's params
checked before the first runs -- and writes

- ``metrics.json``: ``{scenario: {controller: {"tracking_rmse_mm", "slip_mm", "drop_time_s"}}}``
  for ``table3`` / ``bottle`` and ``none`` / ``slip`` / ``mrac`` (``drop_time_s`` null when
  the object was held), the three side by side;

- ``fig13_table3.png``: slip ``x`` against the reference ``x_m``, the slip rate settling, and the
  adapted ``Theta_hat`` against the plant's true ``Theta``;
- ``fig16_17_bottle.png``: slip distance, slip rate (with the thesis's +-0.2 mm/s band), the rate
  the pad itself reports, grip force and bottle mass for the three controllers on one time axis;
- ``grasp_report.md``: the three controllers side by side, then thesis's figure | twin's value |
  within it?
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hydra
import matplotlib
import yaml
from omegaconf import DictConfig

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # after choosing the headless backend

from pipeline.cli import run_cli, user_errors
from pipeline.config import CONFIG_DIR, ConfigError, ControllerConfig, validate_config
from rig.config import RigConfig
from rig.controllers.grasp.anti_slip import check_params, run_closed_loop
from rig.controllers.safety import ControlRun

#: The scenarios and controllers of ``metrics.json``.
SCENARIOS = ("table3", "bottle")
CONTROLLERS = ("none", "slip", "mrac")
#: The figures each run reports in ``metrics.json``.
METRIC_KEYS = ("tracking_rmse_mm", "slip_mm", "drop_time_s")
#: The thesis's band for the slip rate under MRAC after the first impact (ch. II 4.2), mm/s.
THESIS_RATE_BAND_MM_S = 0.2
#: The thesis's settling time of the Table 3 simulation is "around 3 s"; read as 2-4.5 s.
THESIS_SETTLE_S = (2.0, 4.5)
#: Without control the thesis's bottle dropped "in approximately 20 seconds"; read as 18-22 s.
THESIS_DROP_S = (18.0, 22.0)
COLOURS = {"mrac": "tab:blue", "slip": "tab:orange", "none": "goldenrod"}
#: Runs keyed by scenario, then controller.
Runs = dict[str, dict[str, ControlRun]]


@dataclass
class Row:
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


def metrics_table(runs: Runs) -> dict[str, dict[str, dict[str, float | None]]]:
    """``metrics.json``'s content: NaN (not dropped, no figure) becomes ``None``."""

    def _num(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    return {
        sc: {c: {k: _num(runs[sc][c].metrics[k]) for k in METRIC_KEYS} for c in CONTROLLERS}
        for sc in SCENARIOS
    }


def rows_from_runs(runs: Runs) -> list[Row]:
    """The thesis's claims, and what separates each controller from none, with whether it holds."""
    t3 = runs["table3"]["mrac"].metrics
    t3_none, t3_slip = runs["table3"]["none"].metrics, runs["table3"]["slip"].metrics
    mrac, slip, none = (runs["bottle"][c].metrics for c in ("mrac", "slip", "none"))
    lo, hi = THESIS_SETTLE_S
    band = THESIS_RATE_BAND_MM_S

    def _drop(m: dict[str, float]) -> str:
        return f"dropped at {m['drop_time_s']:.1f} s" if m["dropped"] else "held"

    return [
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
    ]


def plot_table3(run: ControlRun, path: Path) -> None:
    """The thesis's Fig. 13 on the twin."""
    tr, t = run.traces, run.t_s
    fig, ax = plt.subplots(3, 1, figsize=(7.0, 7.0), sharex=True)
    ax[0].plot(t, tr["x_mm"], label="x (slip)")
    ax[0].plot(t, tr["x_m_mm"], "--", color="0.3", label="x_m (reference)")
    ax[0].set_ylabel("mm")
    ax[1].plot(t, tr["slip_rate_mm_s"], label="x' (slip rate)")
    tol = run.metrics["slip_rate_tol_mm_s"]
    ax[1].axhspan(-tol, tol, color="tab:green", alpha=0.2, label=f"|x'| < {tol:g} mm/s")
    settle = run.metrics["settle_time_s"]
    if math.isfinite(settle):
        for a in ax:
            a.axvline(settle, color="tab:green", lw=0.8)
    ax[1].set_ylabel("mm/s")
    ax[2].plot(t, tr["theta_hat_mm"], label="Theta_hat")
    ax[2].axhline(run.metrics["theta_true_mm"], ls="--", color="0.3", label="Theta (plant)")
    ax[2].set_ylabel("mm")
    ax[2].set_xlabel("t_s")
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
    ax[4].set_ylabel("bottle kg")
    ax[4].set_xlabel("t_s")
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
) -> list[Row]:
    """Run everything (or take ``runs`` already made on ``rig_cfg`` and ``seed``), write the
    plots, ``metrics.json`` and ``grasp_report.md``; return the rows."""
    runs = run_all(rig_cfg, seed, chosen) if runs is None else runs
    out.mkdir(parents=True, exist_ok=True)
    table = metrics_table(runs)
    (out / "metrics.json").write_text(json.dumps(table, indent=2) + "\n")
    plot_table3(runs["table3"]["mrac"], out / "fig13_table3.png")
    plot_bottle(runs["bottle"], out / "fig16_17_bottle.png")
    rows = rows_from_runs(runs)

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
    lines += ["", "| figure | thesis | twin | holds |", "|---|---|---|---|"]
    lines += [f"| {r.figure} | {r.seed} | {r.twin} | {'yes' if r.ok else 'NO'} |" for r in rows]
    (out / "grasp_report.md").write_text("\n".join(lines) + "\n")
    return rows


def run(cfg: DictConfig, runs: Runs | None = None) -> dict[str, Any]:
    """Write ``reports/grasp/``; return ``{figure: ok}`` plus the output folder."""
    typed = validate_config(cfg)
    check_all(typed.rig, typed.controller)  # before anything runs
    out = Path(typed.paths.reports) / "grasp"
    rows = write_report(typed.rig, typed.rig.seed, out, runs, typed.controller)
    for r in rows:
        print(f"{'ok ' if r.ok else 'NO '} {r.figure}: {r.twin} (seed: {r.seed})")
    return {"out_dir": str(out), **{r.figure: r.ok for r in rows}}


@hydra.main(config_path="../configs", config_name="config", version_base="1.3")
@user_errors
def main(cfg: DictConfig) -> None:
    """Entry point: ``python -m pipeline.grasp_report [rig.seed=N]``."""
    result = run(cfg)
    print(f"wrote {result['out_dir']}/metrics.json, grasp_report.md and 2 plots")


if __name__ == "__main__":
    run_cli(main)
