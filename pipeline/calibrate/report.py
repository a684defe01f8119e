"""One session calibration's report: ``<paths.reports>/calibrate/<session>-<labels>/report.md``.

Every figure in it comes from the calibration's summary. See docs/session_calibration.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.config import Config

#: The report of one calibration, in ``<paths.reports>/calibrate/<session>-<labels>/``.
REPORT = "report.md"


def out_dir(cfg: Config, session: str, labels: str) -> Path:
    """``<paths.reports>/calibrate/<session>-<labels>``: the report of that calibration."""
    return Path(cfg.paths.reports) / "calibrate" / f"{session}-{labels}"


def _num(value: Any, fmt: str = ".3f") -> str:
    return "-" if value is None else format(value, fmt)


def render_report(summary: dict[str, Any], held_out_folds: int) -> str:
    """``report.md`` of one calibration, from its summary (every figure measured by the run)."""
    session, labels = summary["session"], summary["labels"]
    routine = summary.get("routine") or {}
    source = routine.get("processed_file") or routine.get("recording") or "?"
    t = routine.get("t_s") or [float("nan")] * 2
    lines = [
        f"# Session calibration: {session} (labels: {labels})",
        "",
        f"The routine's {summary['rows']} rows ({t[0]:.2f}-{t[1]:.2f} s) from `{source}`, "
        f"fitted in {summary['compute_s']:.2f} s: every target's newest base version adapted "
        "to the session (`rig.estimator.session_calibration`; docs/session_calibration.md). "
        "Every figure in `summary.json` too.",
        "",
    ]
    if labels == "none":
        lines += [
            "labels=none identifies only the rest pose (every joint at its 0 deg stop, no "
            "force): away from rest each curve is its prior, so estimates change little.",
            "",
        ]
    lines += [
        "## The calibrated bank",
        "",
        "| target | base version | calibrated version | folder | manifest SHA-256 |",
        "|---|---|---|---|---|",
    ]
    targets = summary["targets"]
    for target, v in targets.items():
        lines.append(
            f"| {target} | {v['base']} | {v['version']} | `{v['path']}` | "
            f"`{v['manifest_sha256']}` |"
        )
    lines += [
        "",
        "## The fit",
        "",
        "Routine rms: the calibrated (base) estimate against what the routine knows (the camera "
        "labels; without a camera the rest pose), over its known rows. Held-out coverage: the "
        f"routine's bins in {held_out_folds} folds along the range, each fold fitted without its "
        "bins: the share of their rows inside the 95 % interval.",
        "",
        "| target | unit | known rows | bins | routine rms | base routine rms | "
        "held-out 95 % coverage (share) | held-out rows |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for target, v in targets.items():
        lines.append(
            f"| {target} | {v.get('unit') or '-'} | {v.get('known_rows', '-')} | "
            f"{v.get('bins', '-')} | {_num(v.get('routine_rms'))} | "
            f"{_num(v.get('base_routine_rms'))} | {_num(v.get('held_out_coverage'))} | "
            f"{v.get('held_out_rows', 0)} |"
        )
    lines += ["", "## The session curve", "",
              "The calibrated minus the base estimate at each knot of the target's range "
              "(loading direction 0), in the target's unit.", ""]  # fmt: skip
    for target, v in targets.items():
        knots = v.get("knots") or []
        pairs = ", ".join(
            f"{k:g}: {d:+.3f}" for k, d in zip(knots, v.get("shift_at_knots") or [], strict=False)
        )
        lines.append(f"- {target} ({v.get('unit') or '-'}; knot: shift): {pairs}")
        if v.get("identified"):
            lines.append(f"  - identified: {v['identified']}")
    return "\n".join(lines) + "\n"
