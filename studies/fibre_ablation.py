"""Does the fibre earn its place in the posture estimate? The shipped models against the same
models with the intensity ratio as one more input, on fresh twin sessions, in the three modes.

The variant is trained as ``make all`` trains and both are scored by ``studies/new_session.py``.
``--contact-torque`` (``make study-fibre-contact``) records every session with a press that
deflects the finger. Writes ``reports/fibre_ablation/table.md`` (or ``contact_torque.md``) and
its JSON. See docs/session_calibration.md ("When the press deflects the finger").

    python studies/fibre_ablation.py                  # after make all
    python studies/fibre_ablation.py --contact-torque
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import new_session

from pipeline import export, train
from pipeline.config import compose, validate_config
from pipeline.files import write_study
from rig.estimator.artifact import list_versions

ROOT = Path(__file__).resolve().parents[1]

ANGLE_TARGETS = ("theta_total_deg", "theta_dip_deg", "theta_pip_deg", "theta_mcp_deg")
#: The session setting of the deflected-finger case (configs/rig/twin.yaml, contact).
CONTACT_TORQUE = "rig.twin.contact.torque_enabled=true"
#: A relative RMSE change smaller than this reads as "no change" in the contact-torque table.
SAME_FRAC = 0.05


def train_variant(
    root: Path,
    with_intensity: bool = True,
    processed: Path | None = None,
    run: str = "fibercal-intensity",
    models_name: str = "models",
) -> Path:
    """The default model, with the intensity ratio among the angle inputs when asked, trained
    on ``processed`` (default: the default processed sessions); its models folder."""
    base = validate_config(compose([])).model
    features = [*base.features, "intensity_ratio"] if with_intensity else list(base.features)
    models = root / models_name
    overrides = [
        f"paths.outputs={root / 'outputs'}", f"paths.models={models}", "split=loso",
        f"run={run}", f"model.features=[{','.join(features)}]", "train.progress=false",
    ]  # fmt: skip
    if processed is not None:
        overrides.append(f"paths.processed={processed}")
    if not (root / "outputs" / run).exists():
        train.run(compose(overrides))
    if not models.exists():
        export.run(compose([*overrides, f"export.run={run}"]))
    return models


def ablation_table(results: dict[str, dict]) -> str:
    """The default study's table: each cell without / with intensity."""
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
    return "\n".join(lines) + "\n"


def verdict(without: float, with_: float) -> str:
    """``helps`` / ``no help`` / ``worse`` for the RMSE without and with intensity."""
    if with_ < without * (1.0 - SAME_FRAC):
        return "helps"
    if with_ > without * (1.0 + SAME_FRAC):
        return "worse"
    return "no help"


def correction_weights(models: Path) -> dict[str, float]:
    """Each angle target's unseen-session correction weight in a models folder (its newest
    base version's ``model.json``: 0 means the prior alone, the network's inputs unused)."""
    out = {}
    for t in ANGLE_TARGETS:
        base = list_versions(models / t)[-1][1]
        out[t] = float(json.loads((base / "model.json").read_text())["correction_weight"])
    return out


def contact_table(
    results: dict[str, dict], training: list[str], weights: dict[str, dict[str, float]]
) -> str:
    """Per protocol, mode and target: RMSE over all rows and in contact, without / with."""
    without, with_ = results["without intensity"], results["with intensity"]
    lines = [
        "# The fibre when the press deflects the finger (contact torque on)",
        "",
        f"Both variants trained on {', '.join(training)} and scored on fresh twin sessions, all",
        "recorded with `rig.twin.contact.torque_enabled=true`, on the rows after the routine.",
        "RMSE against truth (deg): `all` every row, `contact` the rows with the stage pressing",
        "the tip. Each cell: without / with the intensity ratio, and whether it helps (RMSE",
        f"lower by more than {SAME_FRAC:.0%}), does not (within {SAME_FRAC:.0%}) or is worse.",
        "Modes: `uncalibrated` the exported model, `none` after the camera-free routine,",
        "`camera` after the camera-labelled one. Protocols without presses have no contact rows.",
        "",
        "| session | mode | rows | " + " | ".join(ANGLE_TARGETS) + " |",
        "|---|---|---|" + "---|" * len(ANGLE_TARGETS),
    ]
    counts: dict[str, int] = {"helps": 0, "no help": 0, "worse": 0}
    for name in without:
        for mode in new_session.MODES:
            for rows, key in (("all", mode), ("contact", f"{mode}@contact")):
                if key not in without[name]:
                    continue
                cells = []
                for t in ANGLE_TARGETS:
                    a, b = without[name][key][t]["rmse"], with_[name][key][t]["rmse"]
                    v = verdict(a, b)
                    if rows == "contact":
                        counts[v] += 1
                    cells.append(f"{a:.2f} / {b:.2f} {v}")
                lines.append(f"| {name} | {mode} | {rows} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "In contact, over every session, mode and target: "
        + ", ".join(f"{k} {n}" for k, n in counts.items())
        + ".",
        "",
        "How much of each network's learned correction reaches an unseen session (the session",
        "shift's correction weight, chosen at training on the held-out sessions; 0: the",
        "kinematic prior alone, so no input of the network, the intensity ratio included, can",
        "change the estimate; the calibration routine then adapts that estimate):",
        "",
        "| variant | " + " | ".join(ANGLE_TARGETS) + " |",
        "|---|" + "---|" * len(ANGLE_TARGETS),
    ]
    for variant, w in weights.items():
        lines.append(f"| {variant} | " + " | ".join(f"{w[t]:.2f}" for t in ANGLE_TARGETS) + " |")
    return "\n".join(lines) + "\n"


def run_contact_torque(args: argparse.Namespace) -> None:
    """The deflected-finger study: training and fresh sessions with the contact torque on."""
    root = args.root / "contact_torque"
    training = [
        new_session.record_session(
            root / "train", "mixed", seed, args.routine_s, [CONTACT_TORQUE], prefix="train"
        )
        for seed in args.train_seeds
    ]
    print(f"training sessions: {', '.join(training)}", flush=True)
    processed = root / "train" / "processed"
    variants = {
        "without intensity": train_variant(
            root, False, processed, "fibercal-torque", "models-without"
        ),
        "with intensity": train_variant(
            root, True, processed, "fibercal-torque-intensity", "models-with"
        ),
    }
    metrics = args.out / "contact_torque.json"
    if args.tables_only:
        results = json.loads(metrics.read_text())
        results.pop("training_sessions")
    else:
        results = {v: {} for v in variants}
        for protocol, seed in zip(new_session.PROTOCOLS * 8, args.seeds, strict=False):
            name = new_session.record_session(
                root / "sessions", protocol, seed, args.routine_s, [CONTACT_TORQUE], "-torque"
            )
            for variant, models in variants.items():
                results[variant][name] = new_session.evaluate_session(
                    root / "sessions", name, models, args.routine_s
                )
            print(f"{name}: done", flush=True)
    weights = {v: correction_weights(m) for v, m in variants.items()}
    text = contact_table(results, training, weights)
    figures = None if args.tables_only else {"training_sessions": training, **results}
    write_study(args.out, text, figures, "contact_torque.md", metrics.name)
    print(text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[101, 102, 103, 104])
    ap.add_argument("--routine-s", type=float, default=16.0)
    ap.add_argument("--root", type=Path, default=ROOT / "data" / "fibre_ablation")
    ap.add_argument("--sessions", type=Path, default=ROOT / "data" / "new_session")
    ap.add_argument("--models", type=Path, default=ROOT / "models")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "fibre_ablation")
    ap.add_argument(
        "--contact-torque", action="store_true",
        help="train and score on sessions recorded with the contact torque on",
    )  # fmt: skip
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument(
        "--tables-only", action="store_true",
        help="with --contact-torque: rewrite the table from the saved metrics, scoring nothing",
    )  # fmt: skip
    args = ap.parse_args()
    if args.contact_torque:
        run_contact_torque(args)
        return
    variants = {"without intensity": args.models, "with intensity": train_variant(args.root)}
    results: dict[str, dict] = {v: {} for v in variants}
    for protocol, seed in zip(new_session.PROTOCOLS * 8, args.seeds, strict=False):
        name = new_session.record_session(args.sessions, protocol, seed, args.routine_s)
        for variant, models in variants.items():
            results[variant][name] = new_session.evaluate_session(
                args.sessions, name, models, args.routine_s
            )
    text = ablation_table(results)
    write_study(args.out, text, results)
    print(text)


if __name__ == "__main__":
    main()
