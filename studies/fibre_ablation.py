"""Does the fibre earn its place in the posture estimate? The shipped models against the same
models with the intensity ratio as one more input, on fresh twin sessions, in the three modes.

The variant is trained exactly as ``make all`` trains (``pipeline.train`` on the default
processed sessions, leave-one-session-out for its session prior and shift, the deploy fold
on every row) with ``intensity_ratio`` added to the angle networks' inputs, and exported to
its own models folder. Both are then scored by ``studies/new_session.py`` on the same fresh
sessions (one per protocol), on every row after the routine and on the rows in contact with
the stage. Writes ``reports/fibre_ablation/table.md`` and ``metrics.json``.

    python studies/fibre_ablation.py            # after make all
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import new_session

from pipeline import export, train
from pipeline.config import compose, validate_config

ROOT = Path(__file__).resolve().parents[1]

ANGLE_TARGETS = ("theta_total_deg", "theta_dip_deg", "theta_pip_deg", "theta_mcp_deg")


def train_variant(root: Path) -> Path:
    """The default model with the intensity ratio among the angle inputs; its models folder."""
    base = validate_config(compose([])).model
    features = [*base.features, "intensity_ratio"]
    models = root / "models"
    overrides = [
        f"paths.outputs={root / 'outputs'}", f"paths.models={models}", "split=loso",
        "run=fibercal-intensity", f"model.features=[{','.join(features)}]",
        "train.progress=false",
    ]  # fmt: skip
    if not (root / "outputs" / "fibercal-intensity").exists():
        train.run(compose(overrides))
    if not models.exists():
        export.run(compose([*overrides, "export.run=fibercal-intensity"]))
    return models


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[101, 102, 103, 104])
    ap.add_argument("--routine-s", type=float, default=16.0)
    ap.add_argument("--root", type=Path, default=ROOT / "data" / "fibre_ablation")
    ap.add_argument("--sessions", type=Path, default=ROOT / "data" / "new_session")
    ap.add_argument("--models", type=Path, default=ROOT / "models")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "fibre_ablation")
    args = ap.parse_args()
    variants = {"without intensity": args.models, "with intensity": train_variant(args.root)}
    results: dict[str, dict] = {v: {} for v in variants}
    for protocol, seed in zip(new_session.PROTOCOLS * 8, args.seeds, strict=False):
        name = new_session.record_session(args.sessions, protocol, seed, args.routine_s)
        for variant, models in variants.items():
            results[variant][name] = new_session.evaluate_session(
                args.sessions, name, models, args.routine_s
            )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "metrics.json").write_text(json.dumps(results, indent=2))
    modes = list(dict.fromkeys(m for r in results["without intensity"].values() for m in r))
    lines = [
        "# The fibre in the posture estimate: without and with the intensity ratio",
        "",
        "RMSE against truth (deg) on fresh twin sessions after the routine; `@contact`: the rows",
        "with the stage pressing the tip. Each cell: without / with intensity.",
        "",
        "| session | mode | " + " | ".join(ANGLE_TARGETS) + " |",
        "|---|---|" + "---|" * len(ANGLE_TARGETS),
    ]
    for name in results["without intensity"]:
        for mode in modes:
            if mode not in results["without intensity"][name]:
                continue
            cells = []
            for t in ANGLE_TARGETS:
                a = results["without intensity"][name][mode][t]["rmse"]
                b = results["with intensity"][name][mode][t]["rmse"]
                cells.append(f"{a:.2f} / {b:.2f}")
            lines.append(f"| {name} | {mode} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    (args.out / "table.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
