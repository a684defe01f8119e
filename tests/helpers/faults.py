"""Stopping and starving the stages: signals at seeded random instants, read-only folders.

Real stages in subprocesses with real signals and real file permissions: as root a stage runs
without the capabilities that let root ignore them (``CAP_DAC_OVERRIDE``,
``CAP_DAC_READ_SEARCH``, dropped from its bounding set before exec).
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from tests.helpers.twin_session import SESSION

ROOT = Path(__file__).resolve().parents[2]
PR_CAPBSET_DROP, CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH = 24, 1, 2
READ_ONLY_DIR = (
    stat.S_IRUSR | stat.S_IXUSR | stat.S_IRGRP | stat.S_IXGRP | stat.S_IROTH | stat.S_IXOTH
)


def _without_root_override() -> None:
    """In the child, before exec: drop the capabilities that bypass file permissions."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH):
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


def read_only(folder: Path) -> None:
    """Every folder under ``folder`` (and itself) read-only: r-x for all."""
    for p in [folder, *folder.rglob("*")]:
        if p.is_dir():
            p.chmod(READ_ONLY_DIR)


def run_stage(root: Path, module: str, *args: str) -> subprocess.CompletedProcess:
    """``python -m pipeline.<module> <args>`` from the repository, without root's override."""
    drop = _without_root_override if os.geteuid() == 0 else None
    return subprocess.run(
        [sys.executable, "-m", f"pipeline.{module}", *args, f"hydra.run.dir={root / 'h' / module}"],
        cwd=ROOT, capture_output=True, text=True, timeout=180, preexec_fn=drop,
        env={**os.environ, "HYDRA_FULL_ERROR": ""},
    )  # fmt: skip


def refused(out: subprocess.CompletedProcess, folder: Path) -> None:
    """The stage refused: exit 1 and one ``error:`` line naming ``folder`` and the permission."""
    assert out.returncode == 1, out.stderr[-2000:]
    (line,) = out.stderr.strip().splitlines()
    assert line.startswith("error: ") and "Permission denied" in line and str(folder) in line


def digest(path: Path) -> str:
    """The file's SHA-256."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def stop_at_random(
    args: list[str], signum: int, seed: int, span_s: tuple[float, float], started: Path
):
    """Run ``python -m <args>``; once the stage has started (Hydra made its run folder
    ``started``), send ``signum`` at a seeded instant of ``span_s`` after that."""
    delay = float(np.random.default_rng(seed).uniform(*span_s))
    proc = subprocess.Popen(
        [sys.executable, "-m", *args, f"hydra.run.dir={started}"], cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not started.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(delay)
    if proc.poll() is None:
        proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


def told(code: int, err: str, signum: int) -> None:
    """The user was told in one line (SIGINT, SIGTERM: exit 128 + the signal), or the process
    was killed (SIGKILL), or it finished first."""
    if code == 0:
        return  # it finished before the signal
    if signum == signal.SIGKILL:
        assert code == -signum  # killed outright: nothing can be told, nothing was half-written
        return
    # SIGINT and SIGTERM: one line, 128 + the signal, and nothing of the worker pools' teardown.
    name = signal.Signals(signum).name
    assert code == 128 + signum and "Traceback" not in err, err[-2000:]
    assert err.strip().splitlines()[-1] == f"error: interrupted ({name})", err[-500:]
    assert "leaked" not in err and "resource_tracker" not in err, err[-2000:]


def one_whole_align_set(out: Path) -> None:
    """The table and its report of one run: the old set (with its clocks plot) or the new one
    (``align.plot=false``: no plot), never the table of one beside the report of the other."""
    report = json.loads(out.with_name(f"{SESSION}.report.json").read_text())
    png = out.with_name(f"{SESSION}.clocks.png")
    assert (report["files"]["plot"] is not None) == png.exists()
    assert report["rows"] == len(pd.read_parquet(out))
    md = out.with_name(f"{SESSION}.report.md").read_text()
    assert ("![clock residuals]" in md) == png.exists()


def make_writable(folder: Path) -> None:
    """Every folder under ``folder`` writable again, so pytest can remove it."""
    for p in [folder, *folder.rglob("*")]:
        if p.is_dir():
            p.chmod(0o755)
