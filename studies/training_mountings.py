"""More training mountings: does the daily path meet its goals on fresh ones (study-mountings)?

The default model is trained leave-one-session-out on the first N twin mountings (seeds 1..N,
``mixed`` with the routine, made without rendering) for each N of ``--counts``, and on the
first four with ``--spanning`` (mountings drawn for a high flexor tension); its deploy
fold, as export writes it, meets fresh mountings (one per protocol, routine first, and each
mounting's touch routine) uncalibrated, with ``none``, the camera and touch. Writes
``reports/training_mountings/``. See docs/session_calibration.md ("More training mountings").

    python studies/training_mountings.py [--counts 4 8 12] [--spanning 10 17] [--seeds 401 ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from joblib import Parallel, delayed

from pipeline import train
from pipeline.config import compose, validate_config
from pipeline.dataset import processed_path, read_processed, write_processed
from pipeline.dataset.twin import twin_session
from pipeline.evaluate.deployed import fold_estimator
from pipeline.evaluate.goals import load_goals
from pipeline.evaluate.touch import MODES, figures, pooled, session_modes
from pipeline.files import touch_recording, write_study
from pipeline.run_all import TOUCH_ROUTINE
from pipeline.runs import DEPLOY_FOLD, read_json
from rig.estimator.session_calibration import ROUTINE_PHASES
from rig.touch_calibration import TouchError

ROOT = Path(__file__).resolve().parents[1]
PROTOCOLS = ("sweep", "random", "press", "mixed")
TARGETS = ("theta_total_deg", "theta_dip_deg", "theta_pip_deg", "theta_mcp_deg")


def _write(path: Path, seed: int, protocol: str, name: str, overrides: list[str]) -> None:
    if not path.is_file():
        write_processed(twin_session(seed, protocol, session=name, overrides=overrides), path)


def write_sessions(root: Path, train_seeds: list[int], seeds: list[int]) -> None:
    """The training mountings, and each fresh mounting with its touch recording."""
    jobs = [
        (processed_path(root / "train", f"twin-s{s}"), s, "mixed", f"twin-s{s}",
         ["protocol.calibrate=true"])
        for s in train_seeds
    ]  # fmt: skip
    for seed, protocol in zip(seeds, PROTOCOLS, strict=False):
        name = f"fresh-{protocol}-s{seed}"
        jobs.append((processed_path(root / "fresh", name), seed, protocol, name,
                     ["protocol.calibrate=true"]))  # fmt: skip
        touch = touch_recording(name)
        jobs.append((processed_path(root / "fresh", touch), seed, protocol, touch, TOUCH_ROUTINE))
    Parallel(n_jobs=2)(delayed(_write)(*job) for job in jobs)


def trained(root: Path, train_seeds: list[int]) -> tuple[Path, dict]:
    """The default model trained leave-one-session-out on the mountings ``train_seeds``."""
    run = "mountings-" + "-".join(str(s) for s in train_seeds)
    processed = root / f"train-{run}"
    processed.mkdir(parents=True, exist_ok=True)
    for s in train_seeds:  # the shared tables, linked into this set's folder
        link = processed_path(processed, f"twin-s{s}")
        if not link.exists():
            link.symlink_to(processed_path(root / "train", f"twin-s{s}"))
    run_dir = root / "outputs" / run
    if not (run_dir / "run.json").is_file():
        train.run(compose([
            f"paths.processed={processed}", f"paths.outputs={root / 'outputs'}", f"run={run}",
            "split=loso", "train.progress=false", f"model.targets=[{','.join(TARGETS)}]",
        ]))  # fmt: skip
    return run_dir, read_json(run_dir / "run.json")


def label(train_seeds: list[int]) -> str:
    """``4`` for seeds 1-4, ``1-4, 10, 17`` for a set that is not the first N."""
    k = 0  # the leading run 1, 2, ..., k
    while k < len(train_seeds) and train_seeds[k] == k + 1:
        k += 1
    if k == len(train_seeds):
        return str(k)
    rest = ", ".join(str(s) for s in train_seeds[k:])
    head = {0: "", 1: "1, "}.get(k, f"1-{k}, ")
    return head + rest


def score(root: Path, train_seeds: list[int], seeds: list[int]) -> dict:
    """Per mode, target and fresh mounting the figures after the routine (rows after it)."""
    cfg = validate_config(compose([]))
    run_dir, info = trained(root, train_seeds)
    bases = {t: fold_estimator(run_dir, info, DEPLOY_FOLD, t, cfg.export) for t in TARGETS}
    per: dict[str, dict[str, dict[str, dict]]] = {}
    refused = {}
    for seed, protocol in zip(seeds, PROTOCOLS, strict=False):
        name = f"fresh-{protocol}-s{seed}"
        rows = read_processed(processed_path(root / "fresh", name))
        touch = read_processed(processed_path(root / "fresh", touch_recording(name)))
        try:
            modes, _ = session_modes(cfg, rows, touch, bases, name)
        except TouchError as exc:  # scored without touch; said in the table
            refused[name] = str(exc)
            modes, _ = session_modes(cfg, rows, None, bases, name)
        later = rows[~rows["phase"].astype(str).isin(ROUTINE_PHASES)].reset_index(drop=True)
        for mode, estimators in modes.items():
            for target, est in estimators.items():
                fig = figures(later, target, est)
                per.setdefault(mode, {}).setdefault(target, {})[name] = fig
    return {"count": label(train_seeds), "train_seeds": train_seeds, "per": per,
            "refused": refused,
            "pooled": {mode: {t: pooled(list(s.values())) for t, s in by_t.items()}
                       for mode, by_t in per.items()}}  # fmt: skip


def format_table(results: list[dict], seeds: list[int]) -> str:
    lines = [
        "# More training mountings: the daily path on fresh mountings",
        "",
        f"`make study-mountings`: the default model trained leave-one-session-out on the first N "
        f"twin mountings, its deploy fold as export writes it on fresh mountings (seeds "
        f"{', '.join(str(s) for s in seeds)}, one per protocol, routine first). RMSE vs truth "
        "(deg) / 95 % coverage / share flagged valid on the rows after the routine, pooled.",
        "",
        "| training mountings | mode | " + " | ".join(TARGETS) + " |",
        "|---|---|" + "---|" * len(TARGETS),
    ]
    for r in results:
        for mode in MODES:
            figs = r["pooled"].get(mode)
            if not figs:
                continue
            cells = [
                f"{figs[t]['rmse_truth']:.2f} / {figs[t]['coverage']:.3f} / {figs[t]['valid']:.3f}"
                for t in TARGETS
            ]
            lines.append(f"| {r['count']} | {mode} | " + " | ".join(cells) + " |")
    # The goals the evaluation report checks (configs/evaluation/goals.yaml).
    goals = load_goals()
    daily, touch = goals["daily_path"], goals["touch"]
    touch_deg = {t: touch["max_total_rmse_deg"] if t == "theta_total_deg"
                 else touch["max_joint_rmse_deg"] for t in TARGETS}  # fmt: skip
    lo, hi = daily["coverage_95"]
    lines += ["", f"Goals: camera total and each joint <= {daily['max_rmse_deg']:g} deg; touch "
              f"total <= {touch['max_total_rmse_deg']:g} deg, each joint <= "
              f"{touch['max_joint_rmse_deg']:g} deg; coverage {lo:.2f}-{hi:.2f}; >= "
              f"{100 * daily['min_valid_fraction']:g} % valid.", ""]  # fmt: skip
    for r in results:
        cam, tch = r["pooled"].get("camera", {}), r["pooled"].get("touch", {})
        met_cam = [t for t in TARGETS
                   if cam.get(t, {}).get("rmse_truth", 9e9) <= daily["max_rmse_deg"]]  # fmt: skip
        met_touch = [t for t in TARGETS if tch.get(t, {}).get("rmse_truth", 9e9)
                     <= touch_deg[t]]  # fmt: skip
        valid = min(cam[t]["valid"] for t in TARGETS) if cam else float("nan")
        lines.append(
            f"- {r['count']} mountings: camera RMSE goal met for "
            f"{', '.join(met_cam) or 'no target'}; touch for "
            f"{', '.join(met_touch) or 'no target'}; "
            f"valid {100 * valid:.2f} % "
            f"({'met' if valid >= daily['min_valid_fraction'] else 'NOT met'})."
        )
        for name, why in r["refused"].items():
            lines.append(f"  - {name}: touch refused, scored without it: {why}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", type=int, nargs="+", default=[4, 8, 12])
    ap.add_argument(
        "--spanning", type=int, nargs="*", default=[10, 17],
        help="seeds added to the first four: mountings drawn for a high flexor tension at the "
        "top of the close (seeds 10 and 17: 7.95 and 10.91 N, where seeds 1-4 reach 3.99-5.52)",
    )  # fmt: skip
    ap.add_argument("--seeds", type=int, nargs="+", default=[401, 402, 403, 404])
    ap.add_argument("--root", type=Path, default=ROOT / "data" / "training_mountings")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "training_mountings")
    args = ap.parse_args()
    sets = [list(range(1, n + 1)) for n in sorted(args.counts)]
    if args.spanning:
        sets.append([1, 2, 3, 4, *args.spanning])
    write_sessions(args.root, sorted({s for t in sets for s in t}), args.seeds)
    results = []
    for train_seeds in sets:
        r = score(args.root, train_seeds, args.seeds)
        count = r["count"]
        results.append(r)
        cam = r["pooled"]["camera"]
        print(f"{count} mountings: camera " + "  ".join(
            f"{t.removeprefix('theta_').removesuffix('_deg')} {cam[t]['rmse_truth']:.2f}"
            for t in TARGETS
        ) + f"  valid {min(cam[t]['valid'] for t in TARGETS):.3f}", flush=True)  # fmt: skip
    write_study(args.out, format_table(results, args.seeds), results)
    print(f"wrote {args.out / 'table.md'}")


if __name__ == "__main__":
    main()
