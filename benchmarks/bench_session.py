"""Benchmark: a new mounting's routine to a calibrated bank on disk (``make session``), against
the stages over the whole session of the same mounting (the named baseline).

On the shipped models (copied to a temporary folder), one fresh twin mounting recorded untimed
twice: its routine alone and the routine then ``--protocol``. Timed in alternating rounds:
``pipeline.session.bank_from_routine`` with camera labels and without; ``make extract``, ``make
align`` and ``pipeline.calibrate.run`` over the whole session; ``pipeline.calibrate.run`` on the
whole recording. See docs/session_calibration.md ("The daily path").

    python benchmarks/bench_session.py [--rounds 3] [--protocol mixed] [--seed 301]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline import align, calibrate, capture, extract, session
from pipeline.config import compose, validate_config

#: What the daily path promises on 2 cores, s (camera labels, none).
BUDGET_S = {"camera": 5.0, "none": 1.0}


def _paths(root: Path) -> list[str]:
    return [f"paths.raw={root}", f"paths.interim={root / 'interim'}", f"paths.processed={root}"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=Path("models"))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--protocol", default="mixed")
    ap.add_argument("--seed", type=int, default=301)
    ap.add_argument("--routine-s", type=float, default=16.0)
    args = ap.parse_args()
    if not args.models.is_dir() or not calibrate.base_versions(args.models):
        raise SystemExit(f"bench_session: needs exported models in {args.models}/ (make all)")
    work = Path(tempfile.mkdtemp(prefix="bench-session-"))
    try:
        common = [f"rig.seed={args.seed}", "protocol.calibrate=true",
                  f"protocol.calibrate_s={args.routine_s:g}", "capture.progress=false",
                  "extract.progress=false", "align.plot=false", "overwrite=true"]  # fmt: skip
        routine_dir, whole_dir = work / "routine", work / "whole"
        name = "bench"
        capture.run(compose([
            *common, *_paths(routine_dir), f"session={session.routine_name(name)}",
            f"protocol.phases=[{{kind:rest,duration_s:{session.ROUTINE_TAIL_S}}}]",
        ]))  # fmt: skip
        whole = capture.run(compose([
            *common, *_paths(whole_dir), f"session={name}", f"protocol={args.protocol}",
        ]))  # fmt: skip
        recording = routine_dir / f"{session.routine_name(name)}.mcap"
        print(
            f"seed {args.seed}: routine {args.routine_s:g} s; whole session "
            f"({args.protocol}) {whole['duration_s']:.0f} s, {whole['frames']} frames; "
            f"models: {', '.join(calibrate.base_versions(args.models))}"
        )
        times: dict[str, list[float]] = {"camera": [], "none": [], "baseline": [], "recording": []}
        # One untimed pass of each first: the imports and the detector's first pool, once per
        # process, are not what a round compares.
        for labels in ("camera", "none"):
            models = work / f"models-warm-{labels}"
            shutil.copytree(args.models, models)
            cfg = validate_config(compose([*common, f"paths.models={models}"]))
            session.bank_from_routine(cfg, recording, name, labels, routine_dir)
        for r in range(args.rounds):
            for labels in ("camera", "none"):
                models = work / f"models-{labels}-{r}"
                shutil.copytree(args.models, models)
                cfg = validate_config(compose([*common, f"paths.models={models}",
                                               f"labels={labels}"]))  # fmt: skip
                t0 = time.perf_counter()
                session.bank_from_routine(cfg, recording, name, labels, routine_dir)
                times[labels].append(time.perf_counter() - t0)
            for kind in ("baseline", "recording"):
                models = work / f"models-{kind}-{r}"
                shutil.copytree(args.models, models)
                shutil.rmtree(whole_dir / "interim", ignore_errors=True)  # extracted afresh
                (whole_dir / f"{name}.parquet").unlink(missing_ok=True)
                cfg = compose([*common, *_paths(whole_dir), f"paths.models={models}",
                               f"session={name}", "labels=camera"])  # fmt: skip
                t0 = time.perf_counter()
                if kind == "baseline":
                    extract.run(cfg)
                    align.run(cfg)
                calibrate.run(cfg)
                times[kind].append(time.perf_counter() - t0)
        med = {k: float(np.median(v)) for k, v in times.items()}
        for labels in ("camera", "none"):
            print(
                f"session {labels:<6} routine -> bank on disk: {med[labels]:6.2f} s wall "
                f"(median of {args.rounds}; budget {BUDGET_S[labels]:g} s)"
            )
        print(f"stages over the whole session (baseline): {med['baseline']:6.2f} s wall")
        print(f"calibrate whole recording (routine only): {med['recording']:6.2f} s wall")
        for kind in ("camera", "none", "recording"):
            print(f"ratio baseline / {kind}: {med['baseline'] / med[kind]:.1f}x")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
