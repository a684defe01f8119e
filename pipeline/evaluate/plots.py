"""Plots of an evaluation (matplotlib, Agg): where a person would rather look than read numbers.

One PNG per view (regression, estimate against time with its 95 % band, intensity loss, force
against intensity, loading loops, RMSE by method, the new session, the routine's length); the
list and what each shows: docs/pipeline.md (evaluate).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.evaluate.goals import unit_of
from pipeline.evaluate.metrics import Z95
from rig.estimator.session_calibration import INTERVAL_MODES, ROUTINE_PHASES


def _unit(target: str, brackets: bool = False) -> str:
    """A target's unit after a figure (`` deg``) or an axis name (`` (deg)``)."""
    unit = unit_of(target)
    if not unit:
        return ""
    return f" ({unit})" if brackets else f" {unit}"


def _reference(target: str) -> str:
    """What a target is trained on: the camera's angles, the load cell's force."""
    return "camera label" if target.startswith("theta_") else "load-cell label"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, out_dir: Path, name: str, figures: list[str]) -> None:
    fig.tight_layout()
    fig.savefig(out_dir / name, dpi=110)
    _plt().close(fig)
    figures.append(name)


def make_plots(
    out_dir: Path, metrics: dict[str, Any], df: pd.DataFrame, preds: dict[str, pd.DataFrame]
) -> list[str]:
    """Write every plot into ``out_dir``; return the file names."""
    plt = _plt()
    figures: list[str] = []
    targets = metrics["targets"]
    loso = [k for k in preds if k.startswith("loso-")]
    panels = [("random", ["random"] if "random" in preds else []), ("unseen", loso)]
    panels = [(name, folds) for name, folds in panels if folds]
    kinds = {"random": "random", "unseen": "loso"}

    fig, axes = plt.subplots(
        len(panels), len(targets), figsize=(3.2 * len(targets), 3.2 * len(panels)), squeeze=False
    )
    for i, (name, folds) in enumerate(panels):
        # Every fold of the protocol pooled, as the tables pool them; R and RMSE from metrics.
        p = pd.concat([preds[f] for f in folds], ignore_index=True)
        for j, t in enumerate(targets):
            ax = axes[i, j]
            ok = p["label_ok"].to_numpy(bool) if t.startswith("theta_") else np.ones(len(p), bool)
            y, yhat = p[t].to_numpy()[ok], p[f"pred_{t}"].to_numpy()[ok]
            good = np.isfinite(y) & np.isfinite(yhat)
            ax.plot(y[good], yhat[good], ".", ms=2, alpha=0.4)
            fig_m = metrics["methods"]["model"].get(t, {}).get(kinds[name], {}).get("labels", {})
            if good.sum() > 1:
                lo, hi = np.min(y[good]), np.max(y[good])
                ax.plot([lo, hi], [lo, hi], "k-", lw=0.8)
            where = f"{name} ({len(folds)} fold{'s' if len(folds) > 1 else ''} pooled)"
            ax.set_title(
                f"{where}: {t}\nR = {fig_m.get('r', np.nan):.4f}, "
                f"RMSE {fig_m.get('rmse', np.nan):.2f}{_unit(t)}",
                fontsize=8,
            )
            ax.set_xlabel(f"{_reference(t)}{_unit(t, True)}", fontsize=8)
            ax.set_ylabel(f"estimate{_unit(t, True)}", fontsize=8)
    _save(fig, out_dir, "regression.png", figures)

    if loso and "theta_total_deg" in targets:
        p = preds[loso[-1]].sort_values("t_s")
        fig, ax = plt.subplots(figsize=(10, 3.5))
        t_s = p["t_s"].to_numpy()
        routine = p["phase"].astype(str).isin(ROUTINE_PHASES).to_numpy()
        if routine.any():
            ax.axvspan(t_s[routine].min(), t_s[routine].max(), color="orange", alpha=0.15,
                       label="calibration routine")  # fmt: skip
        mean, std = p["pred_theta_total_deg"].to_numpy(), p["std_theta_total_deg"].to_numpy()
        ax.fill_between(t_s, mean - Z95 * std, mean + Z95 * std, alpha=0.3, label="95 % band")
        ax.plot(t_s, mean, lw=1, label="estimate (uncalibrated)")
        ax.plot(t_s, p["theta_total_deg"], ".", ms=1.5, color="k", label="camera label")
        if "true_theta_total_deg" in p:
            ax.plot(t_s, p["true_theta_total_deg"], lw=0.7, color="g", label="truth")
        ax.set(
            xlabel="t (s)",
            ylabel="total angle (deg)",
            title=f"unseen session {loso[-1][5:]} (one of {len(loso)}: a time plot shows one)",
        )
        ax.legend(fontsize=7, ncol=5)
        _save(fig, out_dir, "estimate_vs_time.png", figures)

    angle = "true_theta_total_deg" if "true_theta_total_deg" in df else "theta_total_deg"
    # Phases are named "<kind>[<index>]" (align), or by kind alone.
    kind = df["phase"].astype(str).str.split("[").str[0]
    fig, ax = plt.subplots(figsize=(5, 4))
    for s, g in df[kind.isin(["sweep", "random"])].groupby("session"):
        ratio = g["intensity_ratio"].clip(lower=1e-6)
        ax.plot(g[angle], 10 * np.log10(ratio), ".", ms=2, label=s)
    ax.set(
        xlabel=f"{angle} (deg)", ylabel="L = 10 log10(I/I0) (dB)", title="intensity loss vs angle"
    )
    ax.legend(fontsize=7)
    _save(fig, out_dir, "intensity_loss.png", figures)

    press = df[kind == "press"]
    if len(press):
        fig, ax = plt.subplots(figsize=(5, 4))
        force = "true_force_n" if "true_force_n" in press else "force_n"
        mcp = press["theta_mcp_deg"].fillna(press.get("true_theta_mcp_deg", np.nan))
        posture = (np.round(mcp / 10.0) * 10).astype("Int64").astype(str)
        groups = [posture]
        if "surface" in press:  # align records the surface on the stage
            groups.append(press["surface"].astype(str))
        for key, g in press.groupby(groups):
            keys = key if isinstance(key, tuple) else (key,)
            label = f"MCP ~{keys[0]} deg" + (f", {keys[1]}" if len(keys) > 1 else "")
            ax.plot(g["intensity_ratio"], g[force], ".", ms=2, label=label)
        ax.set(
            xlabel="intensity ratio I/I0 (dimensionless)",
            ylabel=f"{force} (N)",
            title="force vs intensity (presses)",
        )
        ax.legend(fontsize=7)
        _save(fig, out_dir, "force_vs_intensity.png", figures)

    sweep = df[kind == "sweep"]
    if len(sweep):
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
        for d, label in ((1, "loading"), (-1, "unloading")):
            g = sweep[np.sign(sweep["direction"]) == d]
            axes[0].plot(g["flexor_mm"], g[angle], ".", ms=2, label=label)
            axes[1].plot(g[angle], g["intensity_ratio"], ".", ms=2, label=label)
        axes[0].set(xlabel="flexor travel (mm)", ylabel=f"{angle} (deg)", title="tendon loops")
        axes[1].set(
            xlabel=f"{angle} (deg)",
            ylabel="intensity ratio I/I0 (dimensionless)",
            title="intensity loops",
        )
        for ax in axes:
            ax.legend(fontsize=7)
        _save(fig, out_dir, "loading_loops.png", figures)

    t = "theta_total_deg"
    rows = [(name, m[t]) for name, m in metrics["methods"].items() if t in m]
    if rows:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        x = np.arange(len(rows))
        for kind, off in (("random", -0.2), ("loso", 0.2)):
            vals = [r[1].get(kind, {}).get("labels", {}).get("rmse", np.nan) for r in rows]
            ax.bar(
                x + off, vals, 0.4, label={"random": "random 70/30", "loso": "unseen session"}[kind]
            )
        for key, rec in (metrics.get("thesis_protocols") or {}).items():
            ref = rec["thesis_rmse"]  # the published figure, as the report's table gives it
            ax.axhline(ref, ls="--", lw=0.8, color="grey")
            ax.text(
                len(rows) - 0.5,
                ref,
                f"thesis {key.replace('_', ' ')} (published) {ref:.2f}",
                fontsize=7,
                va="bottom",
                ha="right",
            )
        ax.set_xticks(x, [r[0] for r in rows])
        ax.set(ylabel="total-angle RMSE vs labels (deg)")
        ax.legend(fontsize=7)
        _save(fig, out_dir, "rmse_by_method.png", figures)

    ns = metrics.get("new_session") or {}
    if ns:
        # The held-out sessions after their calibration routine: error by mode, per target;
        # the RMSE in one panel per unit.
        present = {mode for by_mode in ns.values() for mode in by_mode}
        modes = [m for m in INTERVAL_MODES if m in present] + sorted(present - set(INTERVAL_MODES))
        units = sorted({unit_of(t) for t in ns}, key=lambda u: u != "deg")
        fig, axes = plt.subplots(1, len(units) + 1, figsize=(4.5 * (len(units) + 1), 3.5))
        width = 0.8 / len(modes)
        for k, unit in enumerate([*units, None]):
            ts = [t for t in ns if unit is None or unit_of(t) == unit]
            x = np.arange(len(ts))
            for i, mode in enumerate(modes):
                key = "coverage" if unit is None else "rmse_truth"
                vals = [ns[t].get(mode, {}).get(key, np.nan) for t in ts]
                axes[k].bar(x + (i - (len(modes) - 1) / 2) * width, vals, width, label=mode)
            axes[k].set_xticks(x, [t.removeprefix("theta_") for t in ts], fontsize=7)
            if unit is not None:
                axes[k].set(ylabel=f"RMSE after the routine vs truth ({unit})")
        band = (metrics.get("goals") or {}).get("daily_path", {}).get("coverage_95")
        if band:
            axes[-1].axhspan(*band, color="green", alpha=0.1, label="goal")
        axes[-1].set(ylabel="95 % interval coverage (share of rows)", ylim=(0.5, 1.02))
        axes[0].legend(fontsize=7)
        _save(fig, out_dir, "new_session.png", figures)

    plot_routine_length(out_dir, metrics.get("routine_length") or {}, figures)
    return figures


def plot_routine_length(out_dir: Path, rl: dict[str, Any], figures: list[str]) -> None:
    """``routine_length.png``: RMSE after the routine against its length, a panel per target
    (:func:`pipeline.evaluate.routine_length.routine_length_metrics`); nothing without data."""
    if not rl:
        return
    plt = _plt()
    by_target = rl["targets"]
    fig, axes = plt.subplots(1, len(by_target), figsize=(2.6 * len(by_target), 3.0), squeeze=False)
    styles = dict(zip(INTERVAL_MODES, (":", "--", "-"), strict=False))
    for ax, (target, by_mode) in zip(axes[0], by_target.items(), strict=True):
        for mode in [m for m in INTERVAL_MODES if m in by_mode] + sorted(
            set(by_mode) - set(INTERVAL_MODES)
        ):
            style = styles.get(mode, "-.")
            points = by_mode.get(mode, {})
            lengths = sorted(points, key=float)
            ys = [points[k]["rmse_truth"] for k in lengths]
            ax.plot([float(k) for k in lengths], ys, style, marker="o", ms=3, label=mode)
        ax.set(
            title=target.removeprefix("theta_"),
            xlabel="routine length (s)",
            ylabel=f"RMSE after the routine{_unit(target, True)}",
        )
        ax.set_xticks(rl["lengths_s"], [f"{x:g}" for x in rl["lengths_s"]], fontsize=6)
    axes[0, 0].legend(fontsize=6)
    _save(fig, out_dir, "routine_length.png", figures)
