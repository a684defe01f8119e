"""Fault-matrix cells of the stages: signals at seeded random points, two trains of one run,
read-only output folders for align and evaluate.

Real stages in subprocesses with real signals and real file permissions (the helpers are
:mod:`tests.helpers.faults`).
"""

from __future__ import annotations

import contextlib
import errno
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline import align, evaluate, export, train
from pipeline.config import compose
from pipeline.files import pid_alive
from pipeline.recording import read_recording
from pipeline.runs import read_run
from rig.estimator.artifact import load_artifact
from tests.helpers.faults import (
    digest,
    one_whole_align_set,
    read_only,
    refused,
    run_stage,
    stop_at_random,
    told,
)
from tests.helpers.run_fixture import make_run
from tests.helpers.settings import TINY
from tests.helpers.twin_session import SESSION, overrides

ROOT = Path(__file__).resolve().parents[3]
#: The tiny model on one target and every tenth row: these tests need a run, not a good one.
SMALL = [
    *(o for o in TINY if not o.startswith(("model.targets", "model.train_stride"))),
    "model.targets=[theta_total_deg]",
    "model.train_stride=10",
]
pytestmark = [
    pytest.mark.slow,
    pytest.mark.usefixtures("writable_again"),
    pytest.mark.skipif(sys.platform != "linux", reason="Linux"),
]


# -- capture: three signals, each at its own seeded random point -------------------------------
@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGINT, signal.SIGTERM])
def test_capture_stopped_at_random_points_keeps_the_old_recording(tmp_path, signum):
    old = tmp_path / "k.mcap"
    old.write_bytes(b"the good recording")
    partial = tmp_path / "k.mcap.partial"
    delay = float(np.random.default_rng(int(signum)).uniform(0.0, 1.5))
    args = [f"paths.raw={tmp_path}", "session=k", "overwrite=true", "capture.progress=false"]
    args += ["rig.camera.width=320", "rig.camera.height=240", f"hydra.run.dir={tmp_path / 'h'}"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline.capture", *args], cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    # Once the recording has its first chunk (the session's metadata and calibration).
    while not partial.exists() or partial.stat().st_size < 50_000:
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        assert time.monotonic() < deadline, "capture never started writing"
        time.sleep(0.02)
    time.sleep(delay)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert old.read_bytes() == b"the good recording"  # never replaced, whatever the point
    rec = read_recording(partial)  # readable at any point
    assert rec.motor_state.shape[0] > 0
    if signum == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL and rec.recovered
        return
    name = signal.Signals(signum).name
    assert proc.returncode == 128 + signum, err[-2000:]
    assert "Traceback" not in err and f"interrupted by {name}" in err.strip().splitlines()[-1]
    assert not rec.recovered and rec.truncation is not None  # finished, and called truncated


# -- the stage x signal cells test_signals.py leaves out ---------------------------------------
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_stopped_train_keeps_the_earlier_run_or_replaces_it_whole(
    twin_processed, tmp_path, signum
):
    base = [f"paths.processed={twin_processed}", f"paths.outputs={tmp_path}", *SMALL, "run=k"]
    train.run(compose([*base, "split=random"]))
    before = digest(tmp_path / "k" / "run.json")
    # Two fits in two loky workers: their pool is stopped quietly (told: no "leaked" warnings).
    args = ["pipeline.train", *base, "split=random", "overwrite=true", "train.n_jobs=2"]
    code, err = stop_at_random(args, signum, int(signum) * 13, (0.0, 3.0), tmp_path / "h")
    told(code, err, signum)
    if code:
        assert len(err.strip().splitlines()) == 1, err[-2000:]  # that one line, nothing else
    info = read_run(tmp_path / "k")  # the earlier run or a whole new one, never half of one
    if digest(tmp_path / "k" / "run.json") != before:
        assert code == 0 and [f["name"] for f in info["folds"]] == ["random", "deploy"]
    # The process cleaned up its temporary and let go of (removed) the run's lock.
    assert not list(tmp_path.glob("k.tmp-*")) and not (tmp_path / ".k.lock").exists()
    train.run(compose([*base, "split=random", "overwrite=true"]))  # the next run goes through
    assert not list(tmp_path.glob("k.tmp-*")) and not list(tmp_path.glob("k.old-*"))


def _children(pid: int) -> list[int]:
    """The pids of ``pid``'s child processes (Linux ``/proc``)."""
    kids = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):
            kids += [int(k) for k in (task / "children").read_text().split()]
    return kids


def test_a_train_stopped_by_sigterm_during_its_fits_says_one_line(twin_processed, tmp_path):
    base = [f"paths.processed={twin_processed}", f"paths.outputs={tmp_path}", *SMALL, "run=k"]
    args = [*base, "split=random", "train.n_jobs=2", "model.epochs=3000"]  # fits of some seconds
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline.train", *args, f"hydra.run.dir={tmp_path / 'h'}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    # Once loky's two workers (and its resource tracker) run: the fits have begun.
    while len(_children(proc.pid)) < 3:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1]
        time.sleep(0.05)
    workers = _children(proc.pid)
    time.sleep(float(np.random.default_rng(3).uniform(0.0, 1.0)))
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err[-2000:]
    # One line: no traceback, no "leaked semlock/folder" from loky's resource tracker.
    assert err.strip().splitlines() == ["error: interrupted (SIGTERM)"], err[-2000:]
    assert not list(tmp_path.glob("k*")) and not (tmp_path / ".k.lock").exists()
    deadline = time.monotonic() + 30
    while any(pid_alive(w) for w in workers):  # the workers stop with it
        assert time.monotonic() < deadline, [w for w in workers if pid_alive(w)]
        time.sleep(0.05)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_stopped_export_leaves_every_version_loadable(tmp_path: Path, signum: int) -> None:
    fx = make_run(tmp_path / "run", epochs=10)
    first = export.run(compose(fx.overrides()))["models"][0]
    target_dir = Path(first["path"]).parent
    args = ["pipeline.export", *fx.overrides(), "export.force=true"]
    code, err = stop_at_random(args, signum, int(signum) * 17, (0.0, 1.5), tmp_path / "h")
    told(code, err, signum)
    assert load_artifact(target_dir / "latest").target == first["target"]
    assert load_artifact(first["path"]).version == "v1"
    again = export.run(compose([*fx.overrides(), "export.force=true"]))["models"][0]
    assert again["version"] in ("v2", "v3") and not list(target_dir.glob(".tmp-*"))


# -- two trains of one run name at once ---------------------------------------------------------
def test_a_second_train_of_the_run_is_refused_naming_the_first(twin_processed, tmp_path):
    base = [f"paths.processed={twin_processed}", f"paths.outputs={tmp_path}", *SMALL, "run=k"]
    # The first holder: a process holding the run's lock as a running train does (a real
    # train of the tiny model would finish before the second starts).
    hold = (
        "import sys, time; from pathlib import Path; from pipeline.files import exclusive_lock;"
        "cm = exclusive_lock(Path(sys.argv[1]), RuntimeError); cm.__enter__(); time.sleep(600)"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", hold, str(tmp_path / ".k.lock")], cwd=ROOT,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    lock = tmp_path / ".k.lock"
    deadline = time.monotonic() + 60
    while not (lock.exists() and lock.read_text().strip() == str(proc.pid)):
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
        time.sleep(0.05)
    try:
        with pytest.raises(train.TrainBusy, match=rf"run k is being trained .*pid {proc.pid}"):
            train.run(compose([*base, "split=random", "overwrite=true"]))
        # The command line says it in one line, exit 1.
        out = subprocess.run(
            [sys.executable, "-m", "pipeline.train", *base, "split=random", "overwrite=true",
             f"hydra.run.dir={tmp_path / 'h2'}"],
            cwd=ROOT, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert out.returncode == 1, out.stderr[-2000:]
        (line,) = out.stderr.strip().splitlines()
        assert line.startswith("error: ") and f"pid {proc.pid}" in line
        assert not (tmp_path / "k").exists()  # the refused trains wrote nothing
    finally:
        proc.kill()  # the kernel drops a SIGKILLed holder's lock
        proc.wait(timeout=30)
    summary = train.run(compose([*base, "split=random"]))
    assert read_run(Path(summary["out_dir"]))["folds"]


# -- read-only output folders: align and evaluate ----------------------------------------------
def test_align_into_a_read_only_folder(tmp_path: Path, shared_twin_session: dict) -> None:
    src = Path(shared_twin_session["root"])
    for sub in ("raw", "interim", "processed"):
        shutil.copytree(src / sub, tmp_path / sub)
    out = tmp_path / "processed"
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    read_only(out)
    args = overrides(tmp_path, f"session={SESSION}", "overwrite=true", "align.plot=false")
    refused(run_stage(tmp_path, "align", *args), out)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


# -- whole sets: align's table and report, evaluate's report folder ----------------------------
#: In the child: SIGKILL itself right after the first rename of an output set, the worst instant
#: (the new table in place, the old report still beside it).
KILL_MID_SET = """
import os, signal, sys
from pipeline import align, files
from pipeline.config import compose
real = os.replace
def replace_then_die(src, dst):
    real(src, dst)
    if ".tmp-" not in str(dst) and ".set-" not in str(dst):  # a member into its final place
        os.kill(os.getpid(), signal.SIGKILL)
files.os.replace = replace_then_die
align.run(compose(sys.argv[1:]))
"""


def test_an_align_killed_between_its_renames_is_completed_by_the_next(session_copy, tmp_path):
    root = tmp_path / "s"
    shutil.copytree(session_copy, root)
    out = root / "processed" / f"{SESSION}.parquet"
    args = overrides(root, f"session={SESSION}", "overwrite=true", "align.plot=false")
    proc = subprocess.run(
        [sys.executable, "-c", KILL_MID_SET, *args], cwd=ROOT, capture_output=True, text=True,
        timeout=180,
    )  # fmt: skip
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    # The renames the killed align had begun are listed in its journal...
    assert len(list(out.parent.glob(f".{out.name}.set-*"))) == 1
    # ...and the next align (even one refused: the table exists, no overwrite) finishes them.
    cfg = compose(overrides(root, f"session={SESSION}"))
    with pytest.raises(FileExistsError, match="pass overwrite=true"):
        align.run(cfg)
    assert sorted(p.name for p in out.parent.iterdir()) == [
        f"{SESSION}.parquet", f"{SESSION}.report.json", f"{SESSION}.report.md",
    ]  # fmt: skip
    one_whole_align_set(out)  # the new set whole: its report, and no plot left of the old


def test_a_stopped_evaluate_keeps_the_old_report_or_writes_a_whole_new_one(
    twin_processed, tmp_path
):
    base = [f"paths.processed={twin_processed}", f"paths.outputs={tmp_path / 'out'}", *SMALL,
            f"paths.reports={tmp_path / 'rep'}", "run=k", "split=random"]  # fmt: skip
    train.run(compose(base))
    old = tmp_path / "rep" / "k"
    old.mkdir(parents=True)
    (old / "metrics.json").write_text("{}")
    (old / "report.md").write_text("the earlier report")
    before = {p.name: p.read_bytes() for p in old.iterdir()}
    fast = ["evaluate.baselines=[linear,kinematics]", "evaluate.thesis_protocols=false",
            "evaluate.n_jobs=1", "overwrite=true"]  # fmt: skip
    # SIGKILL: nothing of the evaluate runs after it (SIGTERM's one line: the train test above).
    args = ["pipeline.evaluate", *base, *fast]
    code, err = stop_at_random(args, signal.SIGKILL, 1, (0.0, 6.0), tmp_path / "h")
    told(code, err, signal.SIGKILL)
    now = {p.name: p.read_bytes() for p in old.iterdir()}
    if now != before:  # a whole new report (killed after the swap, or done): every figure
        metrics = json.loads(now["metrics.json"])
        assert "report.md" in now and set(metrics["figures"]) <= set(now)
    # The next evaluate (refused here: the report exists) removes what the killed one left.
    with pytest.raises(FileExistsError, match="report exists"):
        evaluate.run(compose(base))
    assert [p.name for p in (tmp_path / "rep").iterdir()] == ["k"]


# -- a full disk: align, train and export name the file and change nothing ---------------------
FULL = Path("/dev/full")


def _onto_a_full_disk(monkeypatch: pytest.MonkeyPatch, cls: type, method: str) -> None:
    """``DataFrame.to_parquet(path)`` or ``Path.write_text`` writes to ``/dev/full`` instead:
    the real device that answers every write with ENOSPC (an injected fault: a really full file
    system needs a mount), so the error is the one the library really raises, naming no file."""
    real = getattr(cls, method)
    if cls is Path:
        monkeypatch.setattr(cls, method, lambda self, *a, **k: real(FULL, *a, **k))
    else:
        monkeypatch.setattr(cls, method, lambda self, path, *a, **k: real(self, FULL, *a, **k))


def _full_disk_named(info: pytest.ExceptionInfo, path: Path) -> None:
    exc = info.value
    assert exc.errno == errno.ENOSPC and str(path) in str(exc), exc
    assert "No space left on device" in str(exc)


def test_a_full_disk_during_align_names_the_file(session_copy, tmp_path, monkeypatch):
    root = tmp_path / "s"
    shutil.copytree(session_copy, root)
    folder = root / "processed"
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    _onto_a_full_disk(monkeypatch, pd.DataFrame, "to_parquet")
    cfg = compose(overrides(root, f"session={SESSION}", "overwrite=true", "align.plot=false"))
    with pytest.raises(OSError) as info:
        align.run(cfg)
    _full_disk_named(info, folder / f"{SESSION}.parquet")
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # nothing changed


def test_a_full_disk_during_train_and_export_names_the_file(twin_processed, tmp_path, monkeypatch):
    base = [f"paths.processed={twin_processed}", f"paths.outputs={tmp_path / 'out'}", *SMALL,
            f"paths.models={tmp_path / 'models'}", "run=k", "split=random"]  # fmt: skip
    train.run(compose(base))
    export.run(compose(base))
    runs, models = sorted((tmp_path / "out").iterdir()), sorted((tmp_path / "models").rglob("*"))
    with monkeypatch.context() as m:
        _onto_a_full_disk(m, pd.DataFrame, "to_parquet")  # the folds' predictions
        with pytest.raises(OSError) as info:
            train.run(compose([*base, "overwrite=true"]))
    _full_disk_named(info, tmp_path / "out" / "k")
    assert sorted((tmp_path / "out").iterdir()) == runs  # the earlier run, no temporary
    _onto_a_full_disk(monkeypatch, Path, "write_text")  # model.json, the card
    with pytest.raises(OSError) as info:
        export.run(compose([*base, "export.force=true"]))
    _full_disk_named(info, tmp_path / "models" / "theta_total_deg" / "v2")
    assert sorted((tmp_path / "models").rglob("*")) == models
