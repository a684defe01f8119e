"""Plots of an evaluation (matplotlib, Agg): where a person would rather look than read numbers.

- ``regression.png``: predicted vs labelled angle per target (random and unseen folds), with R;
- ``estimate_vs_time.png``: the total-angle estimate of an unseen session over time with its
  95 % band, the labels and the truth (the thesis's Figure 48);
- ``intensity_loss.png``: loss ``10 log10(I/I0)`` against total angle per session (Figure 43);
- ``force_vs_intensity.png``: tip force against intensity ratio in the presses, by posture;
- ``loading_loops.png``: total angle against flexor travel, loading and unloading apart;
- ``rmse_by_method.png``: total-angle RMSE of the model and every baseline, both protocols;
- ``new_session.png``: the held-out sessions after their routine, RMSE and coverage by mode;
- ``routine_length.png``: RMSE after the routine against its length, by mode and target.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.evaluate.metrics import Z95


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
    panels = [k for k in ("random", loso[-1] if loso else None) if k in preds]

    fig, axes = plt.subplots(
        len(panels), len(targets), figsize=(3.2 * len(targets), 3.2 * len(panels)), squeeze=False
    )
    for i, fold in enumerate(panels):
        p = preds[fold]
        for j, t in enumerate(targets):
            ax = axes[i, j]
            ok = p["label_ok"].to_numpy(bool) if t.startswith("theta_") else np.ones(len(p), bool)
            y, yhat = p[t].to_numpy()[ok], p[f"pred_{t}"].to_numpy()[ok]
            good = np.isfinite(y) & np.isfinite(yhat)
            ax.plot(y[good], yhat[good], ".", ms=2, alpha=0.4)
            if good.sum() > 1:
                lo, hi = np.min(y[good]), np.max(y[good])
                ax.plot([lo, hi], [lo, hi], "k-", lw=0.8)
                r = np.corrcoef(y[good], yhat[good])[0, 1]
                ax.set_title(f"{fold}: {t}\nR = {r:.4f}", fontsize=8)
            ax.set_xlabel("label", fontsize=8)
            ax.set_ylabel("estimate", fontsize=8)
    _save(fig, out_dir, "regression.png", figures)

    if loso and "theta_total_deg" in targets:
        p = preds[loso[-1]].sort_values("t_s")
        fig, ax = plt.subplots(figsize=(10, 3.5))
        t_s = p["t_s"].to_numpy()
        mean, std = p["pred_theta_total_deg"].to_numpy(), p["std_theta_total_deg"].to_numpy()
        ax.fill_between(t_s, mean - Z95 * std, mean + Z95 * std, alpha=0.3, label="95 % band")
        ax.plot(t_s, mean, lw=1, label="estimate")
        ax.plot(t_s, p["theta_total_deg"], ".", ms=1.5, color="k", label="camera label")
        if "true_theta_total_deg" in p:
            ax.plot(t_s, p["true_theta_total_deg"], lw=0.7, color="g", label="truth")
        ax.set(xlabel="t (s)", ylabel="total angle (deg)", title=f"unseen session {loso[-1][5:]}")
        ax.legend(fontsize=7, ncol=4)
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
            xlabel="intensity ratio I/I0",
            ylabel=f"{force} (N)",
            title="force vs intensity (presses)",
        )
        ax.legend(fontsize=7)
        _save(fig, out_dir, "force_vs_intensity.png", figures)

    sweep = df[kind == "sweep"]
    if len(sweep):
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
        for d, label in ((1, "loading"), (-1, "unloading")):
            g = sweep[sweep["direction"] == d]
            axes[0].plot(g["flexor_mm"], g[angle], ".", ms=2, label=label)
            axes[1].plot(g[angle], g["intensity_ratio"], ".", ms=2, label=label)
        axes[0].set(xlabel="flexor travel (mm)", ylabel=f"{angle} (deg)", title="tendon loops")
        axes[1].set(xlabel=f"{angle} (deg)", ylabel="I/I0", title="intensity loops")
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
        for key, ref in (("random", 2.36), ("loso", 5.69)):
            ax.axhline(ref, ls="--", lw=0.8, color="grey")
            ax.text(
                len(rows) - 0.5, ref, f"thesis {key} {ref}", fontsize=7, va="bottom", ha="right"
            )
        ax.set_xticks(x, [r[0] for r in rows])
        ax.set(ylabel="total-angle RMSE vs labels (deg)")
        ax.legend(fontsize=7)
        _save(fig, out_dir, "rmse_by_method.png", figures)

    ns = metrics.get("new_session") or {}
    if ns:
        # The held-out sessions after their calibration routine: error by mode, per target.
        modes = ("uncalibrated", "none", "camera")
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
        x = np.arange(len(ns))
        for i, mode in enumerate(modes):
            rmse = [ns[t].get(mode, {}).get("rmse_truth", np.nan) for t in ns]
            cover = [ns[t].get(mode, {}).get("coverage", np.nan) for t in ns]
            axes[0].bar(x + (i - 1) * 0.27, rmse, 0.27, label=mode)
            axes[1].bar(x + (i - 1) * 0.27, cover, 0.27, label=mode)
        axes[1].axhspan(0.90, 0.98, color="green", alpha=0.1)
        labels = [t.removeprefix("theta_") for t in ns]
        for ax in axes:
            ax.set_xticks(x, labels, fontsize=7)
        axes[0].set(ylabel="RMSE after the routine (target units)")
        axes[1].set(ylabel="95 % interval coverage", ylim=(0.5, 1.02))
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
    for ax, (target, by_mode) in zip(axes[0], by_target.items(), strict=True):
        for mode, style in (("uncalibrated", ":"), ("none", "--"), ("camera", "-")):
            points = by_mode.get(mode, {})
            lengths = sorted(points, key=float)
            ys = [points[k]["rmse_truth"] for k in lengths]
            ax.plot([float(k) for k in lengths], ys, style, marker="o", ms=3, label=mode)
        ax.set(title=target.removeprefix("theta_"), xlabel="routine length (s)")
        ax.set_xticks(rl["lengths_s"], [f"{x:g}" for x in rl["lengths_s"]], fontsize=6)
    axes[0, 0].set(ylabel="RMSE after the routine")
    axes[0, 0].legend(fontsize=6)
    _save(fig, out_dir, "routine_length.png", figures)
