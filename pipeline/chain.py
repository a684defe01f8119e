"""``make all``: the whole chain on the default twin data set, reusing what is up to date.

capture (the default sessions, two at a time) -> extract -> align -> train (every target, both
split protocols in one run) -> evaluate (baselines, plots, report) -> export (one artifact per
target). Every stage runs in this process through its own ``run(cfg)``, so the chain pays the
imports once. A stage whose outputs are newer than its inputs is skipped and says so; a stage
not built is named plainly rather than skipped in silence.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from pipeline.config import compose, validate_config
from pipeline.workers import dies_with_this_process
from rig.kinematics import tendon_commands_from_total

#: Stage module and what it makes.
STAGES: tuple[tuple[str, str], ...] = (
    ("capture", "data/raw/<session>.mcap"),
    ("extract", "data/interim/<session>/markers.parquet"),
    ("align", "data/processed/<session>.parquet"),
    ("train", "outputs/<run>/"),
    ("evaluate", "reports/<run>/"),
    ("export", "models/<target>/<version>/"),
)


def main(argv: list[str] | None = None) -> int:
    t0 = time.perf_counter()
    overrides = list(sys.argv[1:] if argv is None else argv)
    cfg = validate_config(compose(overrides))
    lo, hi = cfg.rig.finger.total_angle_deg
    joints, flexor, extensor = tendon_commands_from_total(np.array([lo, (lo + hi) / 2, hi]))
    print(f"rig '{cfg.rig.name}' ({cfg.rig.kind}), config valid")
    for total, j, f, e in zip((lo, (lo + hi) / 2, hi), joints, flexor, extensor, strict=True):
        print(
            f"  total {total:6.1f} deg -> DIP/PIP/MCP {j[0]:5.1f}/{j[1]:5.1f}/{j[2]:5.1f} deg, "
            f"flexor {f:5.2f} mm, extensor {e:5.2f} mm"
        )
    missing = [name for name, _ in STAGES if importlib.util.find_spec(f"pipeline.{name}") is None]
    for name, product in STAGES:
        state = "not built yet" if name in missing else "available"
        print(f"  stage {name:<9} -> {product:<42} {state}")
    timings: dict[str, float] = {}
    capture_overrides = [
        f"protocol={cfg.sessions_protocol}",
        f"protocol.calibrate={str(cfg.sessions_calibrate).lower()}",
        *overrides,
    ]
    steps = (
        ("capture", lambda: capture_default_sessions(cfg.sessions, capture_overrides)),
        # Two sessions at a time, one detector process each: each session's reading and writing
        # then overlaps the other's detection (11 % less wall time than 2 workers per session).
        (
            "extract",
            lambda: process_default_sessions(
                "extract",
                cfg.sessions,
                ["extract.n_jobs=1", "extract.progress=false", *overrides],
                2,
            ),
        ),
        ("align", lambda: process_default_sessions("align", cfg.sessions, overrides, 2)),
        ("train", lambda: train_if_stale(overrides)),
        ("evaluate", lambda: evaluate_if_stale(overrides)),
        ("export", lambda: export_run(overrides)),
    )
    for name, step in steps:
        if name in missing:
            print(f"make all: stopping before '{name}', which is not built yet.")
            return 0
        t = time.perf_counter()
        step()
        timings[name] = time.perf_counter() - t
    total = time.perf_counter() - t0
    run = cfg_run(overrides)
    print(
        "make all: done in "
        + f"{total:.0f} s ("
        + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items())
        + ")"
    )
    print(f"  report: {Path(cfg.paths.reports) / run / 'report.md'}")
    print(f"  models: {Path(cfg.paths.models)}/<target>/latest  (list them: make models)")
    return 0


# ------------------------------------------------------------------------------ capture
def _capture_one(overrides: list[str]) -> str:
    """Capture one session in a worker process; return its summary text."""
    from pipeline import capture

    return capture.format_summary(capture.run(compose(overrides)))


def capture_default_sessions(sessions: list[str], overrides: list[str]) -> list[Path]:
    """Capture each default twin session (seeded 1, 2, ...) unless its recording exists.

    Missing sessions are captured two at a time: each twin session is one single-threaded
    simulation, so two cores record two sessions in the time of one.
    """
    from pipeline import capture

    paths, todo = [], []
    for seed, name in enumerate(sessions, start=1):
        session_overrides = [f"session={name}", f"rig.seed={seed}", *overrides]
        path = capture.session_path(validate_config(compose(session_overrides)))
        if path.exists():
            print(f"capture {name}: {path} exists, reused")
        else:
            todo.append([*session_overrides, "capture.progress=false"])
        paths.append(path)
    if len(todo) == 1:
        print(_capture_one(todo[0]))
    elif todo:
        print(f"capture: {len(todo)} twin sessions, two at a time")
        with ProcessPoolExecutor(max_workers=2, **dies_with_this_process()) as pool:
            for summary in pool.map(_capture_one, todo):
                print(summary)
    return paths


# ------------------------------------------------------------------------------ per session
def _run_session(stage: str, overrides: list[str]) -> list[str]:
    """Run a per-session stage for one session (in a worker process); return its summaries."""
    module = importlib.import_module(f"pipeline.{stage}")
    cfg = validate_config(compose(overrides))
    return [module.format_summary(s) for s in module.run(cfg)["sessions"].values()]


def process_default_sessions(
    stage: str, sessions: list[str], overrides: list[str], workers: int = 1
) -> None:
    """Run a per-session stage (extract, align) on each default session whose output is stale.

    ``workers`` > 1 runs sessions in parallel processes (align: one session is mostly one
    core reading its recording; extract parallelises inside a session instead).
    """
    module = importlib.import_module(f"pipeline.{stage}")
    todo = []
    for name in sessions:
        session_overrides = [f"session={name}", "overwrite=true", *overrides]
        if not module.needs_run(validate_config(compose(session_overrides)), name):
            print(f"{stage} {name}: up to date, reused")
        else:
            todo.append(session_overrides)
    if workers > 1 and len(todo) > 1:
        with ProcessPoolExecutor(max_workers=workers, **dies_with_this_process()) as pool:
            results = list(pool.map(_run_session, [stage] * len(todo), todo))
    else:
        results = [_run_session(stage, o) for o in todo]
    for summaries in results:
        for text in summaries:
            print(text)


# ------------------------------------------------------------------------------ run stages
def cfg_run(overrides: list[str]) -> str:
    """The run name the default config gives (``run: ${model.name}-${split.kind}``)."""
    return str(compose(overrides).run)


def _comparable(config: dict[str, Any]) -> dict[str, Any]:
    """The parts of a resolved config that change what train computes."""
    return {k: config.get(k) for k in ("model", "split", "sessions")}


def train_is_fresh(overrides: list[str]) -> bool:
    """Whether ``outputs/<run>`` was trained on exactly today's processed files and config."""
    from pipeline.runs import RunError, read_run, sha256_file

    cfg = compose(overrides)
    run_dir = Path(cfg.paths.outputs) / str(cfg.run)
    try:
        info = read_run(run_dir)
    except RunError:
        return False
    # Train records every file it read as str(path) of this same glob, with its SHA-256.
    files = info.get("training_files", {})
    processed = sorted(Path(cfg.paths.processed).glob("*.parquet"))
    if {str(p) for p in processed} != set(files):
        return False
    if any(sha256_file(p) != files[str(p)] for p in processed):
        return False
    current = OmegaConf.to_container(cfg, resolve=True)
    return _comparable(current) == _comparable(info.get("config", {}))


def train_if_stale(overrides: list[str]) -> None:
    """Train the default run unless it is up to date."""
    from pipeline import train

    if train_is_fresh(overrides):
        print(f"train {cfg_run(overrides)}: up to date, reused")
        return
    print(train.format_summary(train.run(compose(["overwrite=true", *overrides]))))


def evaluate_if_stale(overrides: list[str]) -> None:
    """Evaluate the default run unless its report is newer than the run."""
    from pipeline import evaluate

    cfg = compose(overrides)
    run_json = Path(cfg.paths.outputs) / str(cfg.run) / "run.json"
    metrics = Path(cfg.paths.reports) / str(cfg.run) / "metrics.json"
    if metrics.is_file() and metrics.stat().st_mtime_ns >= run_json.stat().st_mtime_ns:
        print(f"evaluate {cfg.run}: up to date, reused")
        return
    summary = evaluate.run(compose(["overwrite=true", *overrides]))
    fmt = getattr(evaluate, "format_summary", None)
    print(fmt(summary) if fmt else f"evaluate {cfg.run}: {metrics.parent}")


def export_run(overrides: list[str]) -> None:
    """Export every target of the default run (export reuses a version made from the same files)."""
    from pipeline import export

    run = cfg_run(overrides)
    print(export.format_summary(export.run(compose([f"export.run={run}", *overrides]))))


if __name__ == "__main__":
    raise SystemExit(main())
