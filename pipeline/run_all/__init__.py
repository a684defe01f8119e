"""``make all``: every stage on the default twin data set, reusing what is up to date.

capture (the default sessions, two at a time) -> extract -> align -> train -> evaluate ->
export, each through its own ``run(cfg)`` in this process (the imports are paid once); a stage
whose own ``needs_run`` says it is up to date is reused and says so. See docs/pipeline.md
(``make all``).
"""

from __future__ import annotations

import contextlib
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TypedDict

import numpy as np
from omegaconf import DictConfig

from pipeline.config import Config, compose, routine_sessions, validate_config
from pipeline.files import (
    dies_with_this_process,
    routine_paths,
    routine_recording,
    touch_recording,
)
from pipeline.stage import stage as stage_module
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


class RunAllSummary(TypedDict):
    """One ``make all``: each stage's seconds, the run, and where its report and models are."""

    run: str
    timings_s: dict[str, float]
    total_s: float
    report: str
    models: str


def command_line_overrides() -> list[str]:
    """The running Hydra job's overrides (none outside a Hydra job): every stage of ``make all``
    composes its own config from them."""
    from hydra.core.hydra_config import HydraConfig

    return list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []


def run(cfg: DictConfig | Config, overrides: list[str] | None = None) -> RunAllSummary:
    """Run every stage of ``make all`` that is stale, in order, each on the config ``overrides``
    compose (default: the command line's); print each stage's summary as it ends."""
    t0 = time.perf_counter()
    overrides = command_line_overrides() if overrides is None else list(overrides)
    cfg = validate_config(cfg)
    lo, hi = cfg.rig.finger.total_angle_deg
    joints, flexor, extensor = tendon_commands_from_total(np.array([lo, (lo + hi) / 2, hi]))
    print(f"rig '{cfg.rig.name}' ({cfg.rig.kind}), config valid")
    for total, j, f, e in zip((lo, (lo + hi) / 2, hi), joints, flexor, extensor, strict=True):
        print(
            f"  total {total:6.1f} deg -> DIP/PIP/MCP {j[0]:5.1f}/{j[1]:5.1f}/{j[2]:5.1f} deg, "
            f"flexor {f:5.2f} mm, extensor {e:5.2f} mm"
        )
    for name, product in STAGES:
        print(f"  stage {name:<9} -> {product}")
    timings: dict[str, float] = {}
    capture_overrides = [
        f"protocol={cfg.sessions_protocol}",
        f"protocol.calibrate={str(cfg.sessions_calibrate).lower()}",
        *overrides,
    ]
    sessions = [[f"session={name}", *overrides] for name in cfg.sessions]
    # The touch routines (about 30 s) before the routine recordings, longest first: two at a
    # time, the short ones fill in at the end.
    routines = [
        *touch_recordings(cfg, capture_overrides),
        *routine_recordings(cfg, capture_overrides),
    ]
    one_detector = ["extract.n_jobs=1", "extract.progress=false"]
    steps = (
        (
            "capture",
            lambda: capture_default_sessions(cfg.sessions, capture_overrides, routines),
        ),
        # Two sessions at a time, one detector process each: each session's reading and writing
        # then overlaps the other's detection (11 % less wall time than 2 workers per session).
        (
            "extract",
            lambda: process_default_sessions(
                "extract", [[*one_detector, *o] for o in sessions + routines], 2
            ),
        ),
        ("align", lambda: process_default_sessions("align", sessions + routines, 2)),
        ("train", lambda: run_if_stale("train", overrides)),
        ("evaluate", lambda: run_if_stale("evaluate", overrides)),
        (
            "export",
            lambda: run_if_stale("export", [f"export.run={cfg_run(overrides)}", *overrides], False),
        ),
    )
    for name, step in steps:
        t = time.perf_counter()
        step()
        timings[name] = time.perf_counter() - t
    run_name = cfg_run(overrides)
    return {
        "run": run_name,
        "timings_s": timings,
        "total_s": time.perf_counter() - t0,
        "report": str(Path(cfg.paths.reports) / run_name / "report.md"),
        "models": str(Path(cfg.paths.models)),
    }


def format_summary(summary: RunAllSummary) -> str:
    """How long each stage took, and where the report and the models are."""
    timings = ", ".join(f"{k} {v:.0f} s" for k, v in summary["timings_s"].items())
    return "\n".join([
        f"make all: done in {summary['total_s']:.0f} s ({timings})",
        f"  report: {summary['report']}",
        f"  models: {summary['models']}/<target>/latest  (list them: make models)",
    ])  # fmt: skip


# ------------------------------------------------------------------------------ capture
def _capture_one(overrides: list[str]) -> str:
    """Capture one session in a worker process; return its summary text."""
    from pipeline import capture

    return capture.format_summary(capture.run(compose(overrides)))


#: The rest after a routine recording's routine: the protocol's own first phase, kept short.
ROUTINE_TAIL_S = 0.5
#: What a recording that holds only the touch routine sets (a short rest after it).
TOUCH_ROUTINE = [
    "protocol.calibrate=true",
    "protocol.touch=true",
    f"protocol.phases=[{{kind:rest,duration_s:{ROUTINE_TAIL_S}}}]",
]


def session_seed(sessions: list[str], name: str) -> int:
    """The twin seed, so the mounting, of default session ``name``: the n-th is seeded n."""
    return sessions.index(name) + 1


def routine_recordings(cfg: Config, overrides: list[str]) -> list[list[str]]:
    """The overrides of each routine recording ``make all`` makes (``routine_sessions``,
    ``routine_lengths_s``): its session's seed, so its mounting, and only the routine (a short
    rest after it), under ``paths.routines`` so that training never reads it."""
    paths = [f"paths.{key}={path}" for key, path in routine_paths(cfg).items()]
    jobs = []
    for name in routine_sessions(cfg):
        seed = session_seed(cfg.sessions, name)
        # Longest first: two at a time, the short ones fill in at the end.
        for length_s in sorted(cfg.routine_lengths_s, reverse=True):
            jobs.append([
                *overrides, f"session={routine_recording(name, length_s)}", f"rig.seed={seed}",
                "protocol.calibrate=true", f"protocol.calibrate_s={length_s:g}",
                f"protocol.phases=[{{kind:rest,duration_s:{ROUTINE_TAIL_S}}}]",
                "align.plot=false", *paths,  # the session's own clock plot says it
            ])  # fmt: skip
    return jobs


def touch_recordings(cfg: Config, overrides: list[str]) -> list[list[str]]:
    """The overrides of each touch recording ``make all`` makes (``touch_sessions``): its
    session's seed, so its mounting, and only the touch routine (a short rest after it), under
    ``paths.routines`` so that training never reads it."""
    paths = [f"paths.{key}={path}" for key, path in routine_paths(cfg).items()]
    return [
        [
            *overrides,
            f"session={touch_recording(name)}",
            f"rig.seed={session_seed(cfg.sessions, name)}",
            *TOUCH_ROUTINE,
            "align.plot=false",
            *paths,
        ]
        for name in cfg.sessions[: cfg.touch_sessions]
    ]


def capture_default_sessions(
    sessions: list[str], overrides: list[str], routines: list[list[str]] | None = None
) -> list[Path]:
    """Capture each default twin session (seeded 1, 2, ...) and each routine recording
    (:func:`routine_recordings`) unless its recording exists.

    Missing sessions are captured two at a time: each twin session is one single-threaded
    simulation, so two cores record two sessions in the time of one.
    """
    from pipeline import capture

    jobs = [[f"session={n}", f"rig.seed={session_seed(sessions, n)}", *overrides] for n in sessions]
    paths, todo = [], []
    for session_overrides in [*jobs, *(routines or [])]:
        cfg = validate_config(compose(session_overrides))
        path = capture.session_path(cfg)
        if not capture.needs_run(cfg):
            print(f"capture {cfg.session}: {path} exists, reused")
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
def _run_session(stage: str, overrides: list[str]) -> str:
    """Run a per-session stage for one session (in a worker process); return its summary."""
    module = stage_module(stage)
    return module.format_summary(module.run(compose(overrides)))


def process_default_sessions(stage: str, jobs: list[list[str]], workers: int = 1) -> None:
    """Run a per-session stage (extract, align) on each job (one session's overrides) whose
    output is stale.

    ``workers`` > 1 runs sessions in parallel processes (align: one session is mostly one
    core reading its recording; extract parallelises inside a session instead).
    """
    module = stage_module(stage)
    todo = []
    for job in jobs:
        session_overrides = [*job, "overwrite=true"]
        cfg = compose(session_overrides)
        if not module.needs_run(cfg):
            print(f"{stage} {cfg.session}: up to date, reused")
        else:
            todo.append(session_overrides)
    if workers > 1 and len(todo) > 1:
        # Extract's detector on one OpenCV thread in every worker: set here, before the fork
        # (a forked worker cannot change the thread pool it inherited), as each worker is one
        # of the parallel jobs.
        threads = _one_opencv_thread() if stage == "extract" else contextlib.nullcontext()
        with threads, ProcessPoolExecutor(max_workers=workers, **dies_with_this_process()) as pool:
            results = list(pool.map(_run_session, [stage] * len(todo), todo))
    else:
        results = [_run_session(stage, o) for o in todo]
    for text in results:
        print(text)


def _one_opencv_thread() -> contextlib.AbstractContextManager[None]:
    from pipeline.extract.markers import one_opencv_thread  # OpenCV only when extract runs

    return one_opencv_thread()


# ------------------------------------------------------------------------------ run stages
def cfg_run(overrides: list[str]) -> str:
    """The run name the default config gives (``run: ${model.name}-${split.kind}``)."""
    return str(compose(overrides).run)


def run_if_stale(stage: str, overrides: list[str], overwrite: bool = True) -> None:
    """Run ``stage`` on the default config unless its own ``needs_run`` says it is up to date.

    ``overwrite`` lets the stage replace its stale outputs (train, evaluate); export makes a new
    version instead and needs no leave.
    """
    module = stage_module(stage)
    if not module.needs_run(compose(overrides)):
        print(f"{stage} {cfg_run(overrides)}: up to date, reused")
        return
    extra = ["overwrite=true"] if overwrite else []
    print(module.format_summary(module.run(compose([*extra, *overrides]))))
