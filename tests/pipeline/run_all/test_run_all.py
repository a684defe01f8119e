"""``make all``: every stage runs in order on the default sessions; a second run reuses them."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from pipeline import evaluate, run_all, session, train
from pipeline.config import compose
from tests.helpers.settings import SHORT_CAPTURE as SHORT

#: Small and quick everywhere: two short sweep sessions, tiny networks, cheap baselines.
QUICK = [
    "sessions=[c1,c2]",
    "sessions_protocol=sweep",
    *SHORT,
    "rig.camera.fps=10",  # a third of the frames to record and extract; the same stages run
    "protocol.calibrate_s=5",  # the shortest routine: still one close and release
    "routine_sessions=1",  # c1's mounting again with a 6 s routine only
    "routine_lengths_s=[6]",
    "touch_sessions=0",  # evaluate's touch scoring has its own test (test_evaluate_report)
    "align.plot=false",
    "extract.progress=false",
    "model.targets=[theta_total_deg,force_n]",
    "model.hidden_units=3",
    "model.n_restarts=1",
    "model.epochs=10",
    "train.progress=false",
    "train.n_jobs=1",  # tiny fits: a worker pool's start would cost more than them
    "evaluate.n_jobs=1",
    "evaluate.baselines=[linear,kinematics]",
    "evaluate.thesis_protocols=false",
    "evaluate.plots=false",
]


@pytest.mark.slow
def test_make_all_runs_every_stage_then_reuses(tmp_path: Path, capsys) -> None:
    paths = [
        f"paths.{k}={tmp_path / k}"
        for k in ("raw", "interim", "processed", "outputs", "reports", "models", "routines")
    ]
    args = [*paths, *QUICK]

    def make_all() -> None:
        print(run_all.format_summary(run_all.run(compose(args), args)))

    make_all()
    out = capsys.readouterr().out
    assert all(f"stage {name:<9} -> " in out for name, _ in run_all.STAGES)
    for name in ("c1", "c2"):
        assert (tmp_path / "raw" / f"{name}.mcap").is_file()
        assert (tmp_path / "processed" / f"{name}.parquet").is_file()
    run = "fibercal-both"
    assert (tmp_path / "outputs" / run / "run.json").is_file()
    assert (tmp_path / "reports" / run / "metrics.json").is_file()
    for target in ("theta_total_deg", "force_n"):
        assert (tmp_path / "models" / target / "v1" / "manifest.json").is_file()
    assert "make all: done in" in out and str(tmp_path / "reports" / run / "report.md") in out
    # The routine recording is recorded apart, never trained on, and scored by evaluate.
    assert (tmp_path / "routines" / "processed" / "c1-routine6s.parquet").is_file()
    info = json.loads((tmp_path / "outputs" / run / "run.json").read_text())
    assert info["sessions"] == ["c1", "c2"]
    metrics = json.loads((tmp_path / "reports" / run / "metrics.json").read_text())
    rl = metrics["routine_length"]
    assert rl["sessions"] == ["c1"] and rl["lengths_s"] == [5.0, 6.0]
    assert (
        "### Against the routine's length" in (tmp_path / "reports" / run / "report.md").read_text()
    )
    mtime = (tmp_path / "raw" / "c1.mcap").stat().st_mtime_ns

    make_all()
    out = capsys.readouterr().out
    assert "capture c1" in out and "exists, reused" in out
    assert "capture c1-routine6s" in out and "extract c1-routine6s: up to date, reused" in out
    assert "extract c1: up to date, reused" in out and "align c2: up to date, reused" in out
    assert f"train {run}: up to date, reused" in out
    assert f"evaluate {run}: up to date, reused" in out
    assert f"export {run}: up to date, reused" in out and "(written)" not in out and "v2" not in out
    assert (tmp_path / "raw" / "c1.mcap").stat().st_mtime_ns == mtime

    # A new mounting calibrated with make session is not training data: make all only checks.
    report = {p: p.read_bytes() for p in (tmp_path / "reports" / run).rglob("*") if p.is_file()}
    day = [*args, f"paths.sessions={tmp_path / 'sessions'}", "session=day", "rig.seed=9"]
    summary = session.run(compose([*day, "labels=camera", "capture.progress=false"]))
    assert set(summary["targets"]) == {"theta_total_deg", "force_n"}
    make_all()
    out = capsys.readouterr().out
    assert f"train {run}: up to date, reused" in out and "day" not in out
    assert f"evaluate {run}: up to date, reused" in out
    assert f"export {run}: up to date, reused" in out and "(written)" not in out
    for target in ("theta_total_deg", "force_n"):
        names = sorted(p.name for p in (tmp_path / "models" / target).iterdir() if p.is_dir())
        assert names == ["v1", "v1-day-camera"]
    after = {p: p.read_bytes() for p in (tmp_path / "reports" / run).rglob("*") if p.is_file()}
    assert after == report
    # A routine recording newer than the report makes the evaluation stale (and nothing else).
    routine = tmp_path / "routines" / "processed" / "c1-routine6s.parquet"
    later_s = (tmp_path / "reports" / run / "metrics.json").stat().st_mtime + 10.0
    os.utime(routine, (later_s, later_s))
    assert evaluate.needs_run(compose(args)) and not train.needs_run(compose(args))


def test_the_touch_recordings_are_the_sessions_mountings_apart_from_training() -> None:
    """``touch_sessions``: the first sessions' seeds (so their mountings) again, holding only
    the touch routine, under ``paths.routines`` where training never reads."""
    from pipeline.config import validate_config

    cfg = validate_config(compose(["touch_sessions=2", "paths.routines=/r"]))
    jobs = run_all.touch_recordings(cfg, ["protocol=mixed"])
    assert len(jobs) == 2
    for i, job in enumerate(jobs):
        name = cfg.sessions[i]
        sub = validate_config(compose(job))
        assert sub.session == f"{name}-touch" and sub.rig.seed == i + 1
        assert sub.protocol.calibrate and sub.protocol.touch
        assert [p.kind for p in sub.protocol.phases] == ["rest"]
        assert str(sub.paths.raw) == "/r/raw" and str(sub.paths.processed) == "/r/processed"
