"""No orphans: a SIGKILLed stage's workers die with it, and its temporaries go with the next run.

Real stages in subprocesses, real SIGKILL; processes are counted in ``/proc``.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline import train
from pipeline.config import compose
from tests.helpers.settings import TINY
from tests.helpers.twin_session import SESSION, overrides

ROOT = Path(__file__).resolve().parents[3]
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="/proc"),
]


def _children(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (from ``/proc/<n>/stat``'s parent field)."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if fields[0] != "Z":
                parents[int(entry.name)] = int(fields[1])
    out, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parents.items() if p in frontier} - out
        out |= frontier
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie holds no memory; its new parent reaps it


def _kill_when_workers_run(cmd: list[str], n_workers: int) -> set[int]:
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    workers: set[int] = set()
    while len(workers) < n_workers:
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        assert time.monotonic() < deadline, "the stage never started its workers"
        time.sleep(0.1)
        workers = _children(proc.pid)
    time.sleep(1.0)  # mid-work
    workers = _children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    return workers


def _wait_gone(pids: set[int], seconds: float = 30.0) -> set[int]:
    """The pids still alive after ``seconds`` (killed then, so a failure leaves none behind)."""
    # Generous: the watch polls every 0.2 s; an orphan would live for minutes.
    deadline = time.monotonic() + seconds
    while (left := {p for p in pids if _alive(p)}) and time.monotonic() < deadline:
        time.sleep(0.2)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    return left


def test_a_killed_extract_takes_its_workers_with_it(
    tmp_path: Path, shared_twin_session: dict
) -> None:
    root = Path(shared_twin_session["root"])
    shutil.copytree(root / "interim", tmp_path / "interim")
    out = tmp_path / "interim" / SESSION / "markers.parquet"
    before = out.read_bytes()
    args = overrides(root, f"session={SESSION}", "overwrite=true", "extract.n_jobs=2")
    args = [a for a in args if not a.startswith("paths.interim")]
    args += [f"paths.interim={tmp_path / 'interim'}"]
    workers = _kill_when_workers_run(
        [sys.executable, "-m", "pipeline.extract", *args, f"hydra.run.dir={tmp_path}/h"], 2
    )
    assert len(workers) >= 2
    assert _wait_gone(workers) == set()
    assert out.read_bytes() == before  # the earlier output is whole; nothing half-written


def test_a_killed_train_takes_its_workers_with_it(twin_processed: Path, tmp_path: Path) -> None:
    base = [f"paths.processed={twin_processed}", f"paths.outputs={tmp_path}", *TINY, "run=k"]
    train.run(compose([*base, "split=random"]))  # an earlier run of the same name
    before = (tmp_path / "k" / "run.json").read_bytes()
    args = [a for a in base if not a.startswith(("train.n_jobs", "model.epochs"))]
    args += ["train.n_jobs=2", "model.epochs=3000", "overwrite=true", f"hydra.run.dir={tmp_path}/h"]
    workers = _kill_when_workers_run([sys.executable, "-m", "pipeline.train", *args], 2)
    assert len(workers) >= 2
    assert _wait_gone(workers) == set()
    assert (tmp_path / "k" / "run.json").read_bytes() == before  # the earlier run is whole


def test_a_dead_runs_temporary_is_removed_by_the_next_run(twin_processed: Path, tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # its pid names a process that is gone, as a SIGKILLed train's does
    stale = tmp_path / f"t.tmp-{dead.pid}"
    (stale / "random").mkdir(parents=True)
    running = tmp_path / f"other.tmp-{os.getppid()}"  # a live process's: another train at work
    running.mkdir()
    train.run(compose([f"paths.processed={twin_processed}", f"paths.outputs={tmp_path}", *TINY,
                       "run=t", "split=random"]))  # fmt: skip
    assert not stale.exists() and running.exists()
    assert (tmp_path / "t" / "run.json").is_file()
    # A train that goes no further (its run exists, no overwrite) still clears it: a killed
    # train's temporary never outlives the next train of that folder.
    stale.mkdir()
    with pytest.raises(FileExistsError, match="run exists"):
        train.run(compose([f"paths.processed={twin_processed}", f"paths.outputs={tmp_path}",
                           *TINY, "run=t", "split=random"]))  # fmt: skip
    assert not stale.exists() and running.exists()
