"""The align stage's per-session report: clock fits, gaps, drops, and the error against truth.

``<session>.report.json`` holds every figure; ``<session>.report.md`` is the page a person reads,
with ``<session>.clocks.png`` (each device's receive latency above its fitted clock, over the
session: the lower envelope should hug zero, a reset or a drift change shows as a step or a ramp).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from pipeline.files import atomic_write, write_json, write_text

if TYPE_CHECKING:
    from pipeline.align import Aligned
    from pipeline.recording.reader import Recording


def _abs_stats_ms(err_ns: np.ndarray) -> dict[str, float | int | None]:
    e = np.abs(np.asarray(err_ns, dtype=np.float64)) * 1e-6
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"n": 0, "max_ms": None, "p99_ms": None, "median_ms": None}
    return {
        "n": int(e.size),
        "max_ms": float(e.max()),
        "p99_ms": float(np.percentile(e, 99)),
        "median_ms": float(np.median(e)),
    }


def truth_timing_error(result: Aligned, rec: Recording) -> dict[str, Any] | None:
    """|estimated instant - true instant| of frame exposures and board samples (twin only)."""
    truth = rec.truth
    if truth is None or truth.empty or "source" not in truth.columns:
        return None
    out: dict[str, Any] = {}
    tf = truth[truth["source"] == "frame"].drop_duplicates("frame_index")
    if not tf.empty:
        true_t = (
            tf.set_index(tf["frame_index"].astype(np.int64))["t_ns"]
            .reindex(rec.frames["index"].to_numpy(np.int64))
            .to_numpy(np.float64)
        )
        out["frame_exposure"] = _abs_stats_ms(result.exposure_ns - true_t)
    steps = truth[truth["source"] == "step"]
    if not steps.empty and "board" in result.clocks:
        keys = ["board_device_time_us", "board_host_time_ns"]
        st = steps[[*keys, "t_ns"]].dropna().astype(np.int64)
        board = rec.board[["device_time_us", "host_time_ns"]].astype(np.int64)
        board = board.assign(est=result.clocks["board"].host_time_ns)
        m = board.merge(st, left_on=["device_time_us", "host_time_ns"], right_on=keys)
        out["board_sample"] = _abs_stats_ms(m["est"].to_numpy() - m["t_ns"].to_numpy())
    return out or None


def build_report(
    result: Aligned, rec: Recording, session: str, src: Path, labels: Path, out: Path
) -> dict[str, Any]:
    """Every figure of one aligned session, JSON-ready."""
    rows = result.rows
    report: dict[str, Any] = {
        "session": session,
        "inputs": {"recording": str(src), "markers": str(labels)},
        "output": str(out),
        "rows": len(rows),
        "label_ok_rows": int(rows["label_ok"].sum()),
        "duration_s": float(rows["t_s"].max()) if len(rows) else 0.0,
        "dropped": dict(result.dropped),
        "clocks": {name: fit.summary() for name, fit in result.clocks.items()},
        "gaps": [g.as_dict(result.t0_ns) for g in result.gaps],
        **result.info,
    }
    truth = truth_timing_error(result, rec)
    if truth is not None:
        report["truth_timing_error"] = truth
    if "true_theta_total_deg" in rows.columns:
        ok = rows[rows["label_ok"]]
        e = np.abs(ok["theta_total_deg"] - ok["true_theta_total_deg"]).to_numpy()
        report["truth_label_error_deg"] = {
            "median": float(np.median(e)) if e.size else None,
            "p95": float(np.percentile(e, 95)) if e.size else None,
        }
    return report


def _markdown(report: dict[str, Any], png: str | None) -> str:
    lines = [
        f"# Alignment of session `{report['session']}`",
        "",
        f"{report['rows']} rows ({report['label_ok_rows']} label_ok) over "
        f"{report['duration_s']:.1f} s -> `{report['output']}`.",
        f"I0 {report['i0_counts']:.2f} counts (recorded: {report['i0_counts_recorded']}); rest "
        f"ticks {report['rest_ticks']}.",
        "",
        "## Clocks",
        "",
        "| device | samples | drift ppm | resets | wraps | latency p50 / p99 / max ms |",
        "|---|---|---|---|---|---|",
    ]
    for name, c in report["clocks"].items():
        r = c["residual_ms"]
        lines.append(
            f"| {name} | {c['n']} | {c['drift_ppm']:.1f} | {len(c['resets'])} | {c['wraps']} | "
            f"{r['p50']:.3f} / {r['p99']:.3f} / {r['max']:.3f} |"
        )
    lines += ["", "## Rows dropped", ""]
    lines += [f"- {k}: {v}" for k, v in report["dropped"].items()] or ["- none"]
    lines += ["", "## Gaps", ""]
    lines += [
        f"- {g['stream']}: {g['start_s']:.3f}-{g['end_s']:.3f} s ({g['duration_s'] * 1e3:.0f} ms)"
        for g in report["gaps"]
    ] or ["- none"]
    t = report.get("truth_timing_error")
    if t:
        lines += ["", "## Against the twin's truth", ""]
        for k, s in t.items():
            if s["n"]:
                lines.append(
                    f"- {k}: |estimated - true instant| max {s['max_ms']:.3f} ms, p99 "
                    f"{s['p99_ms']:.3f} ms over {s['n']}"
                )
    if png:
        lines += ["", f"![clock residuals]({png})"]
    return "\n".join(lines) + "\n"


def plot_clocks(result: Aligned, path: Path) -> Path:
    """Receive latency above each fitted clock over the session (one panel per device)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fits = result.clocks
    fig, axes = plt.subplots(len(fits), 1, figsize=(9, 2.2 * len(fits)), sharex=True, squeeze=False)
    for ax, (name, fit) in zip(axes[:, 0], fits.items(), strict=True):
        t = (fit.host_time_ns - result.t0_ns) * 1e-9
        ax.plot(t, fit.residual_ms, ".", ms=1.5)
        for r in fit.resets:
            ax.axvline(t[r], color="r", lw=0.8)
        ax.set_ylabel(f"{name}\nms")
        ax.set_title(f"{name}: drift {fit.drift_ppm:.1f} ppm, {len(fit.resets)} resets", fontsize=9)
    axes[-1, 0].set_xlabel("host time since the first exposure, s")
    fig.suptitle("receive time minus fitted device clock (lower envelope = 0)", fontsize=10)
    fig.tight_layout()
    try:
        return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=90, format="png"))
    finally:
        plt.close(fig)


def report_paths(out: Path) -> dict[str, Path]:
    """``json``, ``markdown`` and ``plot``: the report files beside the dataset ``out``."""
    stem = out.name[: -len(".parquet")] if out.name.endswith(".parquet") else out.stem
    return {
        "json": out.with_name(f"{stem}.report.json"),
        "markdown": out.with_name(f"{stem}.report.md"),
        "plot": out.with_name(f"{stem}.clocks.png"),
    }


def write_report(
    report: dict[str, Any],
    result: Aligned,
    out: Path,
    plot: bool = True,
    dest: Callable[[Path], Path] = lambda p: p,
) -> None:
    """``<session>.report.json``, ``.report.md`` and (``plot``) ``.clocks.png`` beside ``out``,
    each written to ``dest(<its path>)`` (a set's temporary)."""
    paths = report_paths(out)
    png = None
    if plot:
        plot_clocks(result, dest(paths["plot"]))
        png = paths["plot"].name
    report["files"] = {"json": paths["json"].name, "markdown": paths["markdown"].name, "plot": png}
    write_json(dest(paths["json"]), report)
    write_text(dest(paths["markdown"]), _markdown(report, png))


def format_summary(report: dict[str, Any]) -> str:
    """A few lines for the terminal."""
    clocks = ", ".join(
        f"{n} {c['drift_ppm']:.0f} ppm/{len(c['resets'])} resets"
        for n, c in report["clocks"].items()
    )
    line = (
        f"align {report['session']}: {report['rows']} rows ({report['label_ok_rows']} label_ok), "
        f"dropped {report['dropped'] or 'none'}, gaps {len(report['gaps'])}; clocks: {clocks}; "
        f"{report.get('timing_s', {}).get('total', float('nan')):.2f} s -> {report['output']}"
    )
    if report.get("truncated"):
        line += f"\n  TRUNCATED recording: {report['truncated']}"
    if report.get("no_label"):
        line += f"\n  NO LABEL: {report['no_label']}"
    for warning in report.get("recording_warnings", []):
        line += f"\n  recording: {warning}"
    t = report.get("truth_timing_error") or {}
    parts = [
        f"{k} max {s['max_ms']:.3f} ms (p99 {s['p99_ms']:.3f})" for k, s in t.items() if s["n"]
    ]
    if parts:
        line += "\n  timing vs truth: " + "; ".join(parts)
    return line


def residual_table(result: Aligned) -> pd.DataFrame:
    """Long table (device, t_s, residual_ms) of every clock's residuals, for notebooks."""
    parts = [
        pd.DataFrame(
            {
                "device": name,
                "t_s": (fit.host_time_ns - result.t0_ns) * 1e-9,
                "residual_ms": fit.residual_ms,
            }
        )
        for name, fit in result.clocks.items()
    ]
    return pd.concat(parts, ignore_index=True)
