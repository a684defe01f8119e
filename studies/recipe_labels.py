"""The thesis recipe against the camera labels' error: why ``make all`` gives a lower one-session
figure than the twin report.

The twin report scores the recipe on rows with the label-error model (0.3 deg per joint, the
thesis's camera); ``make all`` on labels from rendered frames. This study measures the recipe's
three protocols on the same twin sessions at several label errors, beside the error ``make
all``'s labels have against the truth and its own figures. Writes ``reports/recipe_labels/``.
See docs/results.md.

    python studies/recipe_labels.py [--sigmas 0.3 0.1 0.05 0]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from pipeline.dataset.twin import LABEL_SIGMA_DEG
from pipeline.evaluate.report import THESIS_RMSE_DEG
from pipeline.files import write_study
from pipeline.twin_report.tuning import PROTOCOLS, SEEDS, measure_thesis_recipe

ROOT = Path(__file__).resolve().parents[1]
JOINTS = ("dip", "pip", "mcp", "total")


def make_all_figures(metrics: Path) -> tuple[dict[str, float], dict[str, float]] | None:
    """``make all``'s own recipe figures (against the labels, deg) and its camera labels' RMS
    against the truth per joint (deg, as its evaluation measured them), if it has run."""
    if not metrics.is_file():
        return None
    m = json.loads(metrics.read_text())
    protocols = m.get("thesis_protocols", {})
    own = {k: float(protocols[k]["rmse_labels"]) for k in PROTOCOLS if k in protocols}
    errors = m.get("label_error", {})
    labels = {
        j: float(errors[f"theta_{j}_deg"]["rmse"]) for j in JOINTS if f"theta_{j}_deg" in errors
    }
    return own, labels


def table(rows: list[dict[str, Any]], labels: dict | None, own: dict | None) -> list[str]:
    """The study's page."""
    keys = list(PROTOCOLS)
    lines = [
        "# The thesis recipe against the camera labels' error",
        "",
        f"`make study-recipe-labels`: the thesis recipe on twin sessions {SEEDS[0]}-{SEEDS[-1]} "
        "(mixed protocol after the routine, rows from the twin's devices, as the twin report "
        "builds them) with camera labels that err by the given sigma per joint, total-angle "
        "RMSE against the labels (deg). The twin report's label-error model is "
        f"{LABEL_SIGMA_DEG:g} deg.",
        "",
        "| label error per joint (deg) | " + " | ".join(PROTOCOLS[k] for k in keys) + " |",
        "|---|" + "---|" * len(keys),
        "| thesis | " + " | ".join(f"{THESIS_RMSE_DEG[k]:.2f}" for k in keys) + " |",
    ]
    for r in rows:
        cells = " | ".join(f"{r['rmse_deg'][k]:.2f}" for k in keys)
        lines.append(f"| {r['label_sigma_deg']:g} | {cells} |")
    if own is not None:
        cells = " | ".join(f"{own[k]:.2f}" if k in own else "-" for k in keys)
        lines.append(f"| `make all` (rendered frames, marker labels) | {cells} |")
    if labels:
        lines += [
            "",
            "`make all`'s marker labels against the truth, RMS (deg): "
            + ", ".join(
                f"{j.upper() if j != 'total' else 'total'} {v:.3f}" for j, v in labels.items()
            )
            + ".",
        ]
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.3, 0.1, 0.05, 0.0])
    ap.add_argument(
        "--metrics", type=Path, default=ROOT / "reports" / "fibercal-both" / "metrics.json"
    )
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "recipe_labels")
    args = ap.parse_args(argv)
    if any(s < 0 for s in args.sigmas):
        print("error: --sigmas: a label error is at least 0 deg", file=sys.stderr)
        return 1
    rows = []
    for sigma in args.sigmas:
        figures = measure_thesis_recipe(label_sigma_deg=sigma)
        rows.append(
            {"label_sigma_deg": sigma, "rmse_deg": figures.rmse_deg, "folds_deg": figures.folds_deg}
        )
        print(
            f"labels {sigma:g} deg: "
            + ", ".join(f"{k} {v:.2f}" for k, v in figures.rmse_deg.items()),
            flush=True,
        )
    own, labels = make_all_figures(args.metrics) or (None, None)
    lines = table(rows, labels, own)
    figures = {"recipe": rows, "make_all_label_rms_deg": labels, "make_all": own}
    write_study(args.out, "\n".join(lines), figures)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
