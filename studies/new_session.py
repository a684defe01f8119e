"""How the shipped models hold on sessions no one trained on: uncalibrated, and after the
session-calibration routine with camera labels and without (``make study-new-session``).

Fresh twin sessions (one per protocol) go through capture, extract, align and
``pipeline.calibrate``; each target's estimator is scored against the truth on the rows after
the routine (RMSE, 95 % coverage, share valid). Writes ``reports/new_session/table.md`` and
``metrics.json``. See docs/session_calibration.md.

    python studies/new_session.py [--seeds 201 202 203 204]
    python studies/new_session.py --lengths 5 10 20 40 --seeds 121 122   # routine_length.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import align, calibrate, capture, extract
from pipeline.config import compose, validate_config
from pipeline.evaluate.metrics import Z95
from pipeline.files import study_folder, write_study
from rig.estimator import LiveEstimator
from rig.estimator.artifact import list_versions
from rig.estimator.session_calibration import ROUTINE_PHASES

ROOT = Path(__file__).resolve().parents[1]

PROTOCOLS = ("sweep", "random", "press", "mixed")
MODES = ("uncalibrated", "none", "camera")


def record_session(
    root: Path,
    protocol: str,
    seed: int,
    routine_s: float,
    extra: list[str] | None = None,
    tag: str = "",
    prefix: str = "new",
) -> str:
    """Capture, extract and align one fresh twin session with the routine first (``extra``:
    more overrides, e.g. of the twin, named by ``tag`` in the session's name)."""
    name = f"{prefix}-{protocol}-s{seed}{tag}"
    overrides = [*(extra or []),
        f"paths.raw={root / 'raw'}", f"paths.interim={root / 'interim'}",
        f"paths.processed={root / 'processed'}", f"session={name}", f"rig.seed={seed}",
        f"protocol={protocol}", "protocol.calibrate=true", f"protocol.calibrate_s={routine_s}",
        "capture.progress=false", "extract.progress=false", "align.plot=false",
        "overwrite=true",
    ]  # fmt: skip
    cfg = compose(overrides)
    if not (root / "processed" / f"{name}.parquet").exists():
        capture.run(cfg)
        extract.run(cfg)
        align.run(cfg)
    return name


def score(est: LiveEstimator, rows: pd.DataFrame) -> dict[str, float]:
    e = calibrate.estimate_rows(est, rows)
    truth = rows[f"true_{est.target}"].to_numpy(np.float64)
    err = np.asarray(e.value, np.float64) - truth
    ok = np.isfinite(err)
    inside = np.abs(err[ok]) <= Z95 * np.asarray(e.std, np.float64)[ok]
    return {
        "rmse": float(np.sqrt(np.mean(err[ok] ** 2))),
        "coverage": float(inside.mean()),
        "valid": float(np.mean(np.asarray(e.valid, bool))),
        "n": int(ok.sum()),
    }


def evaluate_session(root: Path, name: str, models: Path, routine_s: float) -> dict:
    df = pd.read_parquet(root / "processed" / f"{name}.parquet")
    later = df[~df["phase"].astype(str).isin(ROUTINE_PHASES)].reset_index(drop=True)
    rest = df[df["phase"].astype(str) == ROUTINE_PHASES[0]].reset_index(drop=True)
    out: dict[str, dict] = {}
    for mode in MODES:
        if mode != "uncalibrated":
            cfg = validate_config(compose([
                f"paths.raw={root / 'raw'}", f"paths.interim={root / 'interim'}",
                f"paths.processed={root / 'processed'}", f"paths.models={models}",
                f"session={name}", f"labels={mode}", f"protocol.calibrate_s={routine_s}",
                f"paths.reports={root / 'reports'}", "overwrite=true",
            ]))  # fmt: skip
            summary = calibrate.run(cfg)
        for target_dir in sorted(p for p in models.iterdir() if p.is_dir()):
            base = list_versions(target_dir)[-1][1]
            path = (
                base
                if mode == "uncalibrated"
                else Path(summary["targets"][target_dir.name]["path"])
            )
            est = LiveEstimator.load(path)
            out.setdefault(mode, {})[target_dir.name] = score(est, later)
            contact = later[later["stage_mm"].to_numpy(np.float64) > 0.05]
            if len(contact):
                out.setdefault(f"{mode}@contact", {})[target_dir.name] = score(est, contact)
            if mode == "uncalibrated":
                # What the camera-free routine can see: the deployed model's error at rest.
                out.setdefault("uncalibrated@rest", {})[target_dir.name] = score(est, rest)
    return out


def pooled(results: dict, mode: str, target: str) -> dict[str, float]:
    rows = [r[mode][target] for r in results.values()]
    n = np.array([r["n"] for r in rows], float)
    return {
        "rmse": float(np.sqrt(np.sum(n * np.square([r["rmse"] for r in rows])) / n.sum())),
        "coverage": float(np.sum(n * np.array([r["coverage"] for r in rows])) / n.sum()),
        "valid": float(np.sum(n * np.array([r["valid"] for r in rows])) / n.sum()),
    }


def table(results: dict) -> str:
    targets = sorted(next(iter(results.values()))["uncalibrated"])
    lines = [
        "| session | mode | " + " | ".join(targets) + " |",
        "|---|---|" + "---|" * len(targets),
    ]
    for name in [*results, "pooled"]:
        for mode in (*MODES, "uncalibrated@rest"):
            cells = []
            for t in targets:
                r = pooled(results, mode, t) if name == "pooled" else results[name][mode][t]
                cells.append(f"{r['rmse']:.2f} / {r['coverage']:.2f} / {r['valid']:.3f}")
            lines.append(f"| {name} | {mode} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def routine_lengths(args: argparse.Namespace) -> None:
    """RMSE after the routine against its length, per target and label mode: a table and a plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_length: dict[float, dict] = {}
    for length in args.lengths:
        results = {}
        for protocol, seed in zip(PROTOCOLS * 8, args.seeds, strict=False):
            name = record_session(args.root, protocol, seed, length, [], f"-r{length:g}")
            results[name] = evaluate_session(args.root, name, args.models, length)
        by_length[length] = results
        print(f"routine {length:g} s: done", flush=True)
    targets = sorted(next(iter(next(iter(by_length.values())).values()))["uncalibrated"])
    fig, axes = plt.subplots(1, len(targets), figsize=(3.2 * len(targets), 3.2))
    lines = [
        "| routine (s) | mode | " + " | ".join(targets) + " |",
        "|---|---|" + "---|" * len(targets),
    ]
    for mode in MODES:
        for length, results in by_length.items():
            cells = [f"{pooled(results, mode, t)['rmse']:.2f}" for t in targets]
            lines.append(f"| {length:g} | {mode} | " + " | ".join(cells) + " |")
        for ax, t in zip(axes, targets, strict=True):
            ys = [pooled(by_length[x], mode, t)["rmse"] for x in args.lengths]
            ax.plot(args.lengths, ys, marker="o", label=mode)
    for ax, t in zip(axes, targets, strict=True):
        ax.set(title=t, xlabel="routine length (s)", ylabel="RMSE after the routine")
        ax.set_xscale("log", base=2)
        ax.set_xticks(args.lengths, [f"{x:g}" for x in args.lengths])
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    text = "# RMSE after the routine against its length (fresh twin sessions)\n\n" + "\n".join(
        lines
    )
    with study_folder(args.out) as out:
        fig.savefig(out / "routine_length.png", dpi=110)
        (out / "routine_length.md").write_text(text + "\n")
    print(text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[101, 102, 103, 104])
    ap.add_argument("--routine-s", type=float, default=16.0)
    ap.add_argument(
        "--lengths", type=float, nargs="+", default=None,
        help="instead: score routines of these lengths (s), e.g. 5 10 20 40",
    )  # fmt: skip
    ap.add_argument("--root", type=Path, default=ROOT / "data" / "new_session")
    ap.add_argument("--models", type=Path, default=ROOT / "models")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "new_session")
    args = ap.parse_args()
    if args.lengths:
        routine_lengths(args)
        return
    results = {}
    for protocol, seed in zip(PROTOCOLS * 8, args.seeds, strict=False):
        name = record_session(args.root, protocol, seed, args.routine_s)
        results[name] = evaluate_session(args.root, name, args.models, args.routine_s)
        print(f"{name}: done", flush=True)
    text = (
        "# New sessions: the shipped models on fresh twin sessions (rows after the routine)\n\n"
        "Each cell: RMSE against truth / share inside the 95 % interval / share flagged valid.\n\n"
        + table(results)
        + "\n"
    )
    write_study(args.out, text, results)
    print(text)


if __name__ == "__main__":
    main()
