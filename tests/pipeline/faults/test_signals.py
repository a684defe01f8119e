"""SIGKILL, SIGINT and SIGTERM at seeded random points of extract, align, train and export.

The points fall in the stage's work, after start-up (a Ctrl-C while Python is still importing
gets Python's own KeyboardInterrupt report).

Each stage replaces an existing output (``overwrite=true``) in a subprocess and is stopped at a
random instant: the earlier output survives byte for byte, or a whole new one took its place;
never a half-written file. The user is told in one line (SIGINT, SIGTERM: exit 128 + the
signal), or the process simply ended (SIGKILL).
"""

from __future__ import annotations

import hashlib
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

from pipeline import export
from pipeline.config import compose
from rig.artifact import load_artifact
from tests.helpers.run_fixture import make_run
from tests.helpers.twin_session import SESSION, overrides

ROOT = Path(__file__).resolve().parents[3]
pytestmark = pytest.mark.slow


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _stop_at_random(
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


def _told(code: int, err: str, signum: int) -> None:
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


@pytest.fixture(scope="module")
def session_copy(tmp_path_factory: pytest.TempPathFactory, shared_twin_session: dict) -> Path:
    """The shared twin session's raw, interim and processed files, in a folder of its own."""
    src = Path(shared_twin_session["root"])
    dst = tmp_path_factory.mktemp("signals")
    for sub in ("raw", "interim", "processed"):
        shutil.copytree(src / sub, dst / sub)
    return dst


@pytest.mark.parametrize(
    ("stage", "signum"),
    # SIGKILL of extract and train: tests/pipeline/faults/test_orphans.py (workers and outputs).
    # SIGINT and SIGTERM are handled alike by every stage (pipeline.cli).
    [
        ("extract", signal.SIGINT),
        ("extract", signal.SIGTERM),
        ("align", signal.SIGINT),
        ("align", signal.SIGKILL),
        ("align", signal.SIGTERM),
    ],
)
def test_a_stopped_stage_keeps_or_replaces_its_output_whole(session_copy, tmp_path, stage, signum):
    root = tmp_path / "s"
    shutil.copytree(session_copy, root)
    out = (
        root / "interim" / SESSION / "markers.parquet"
        if stage == "extract"
        else root / "processed" / f"{SESSION}.parquet"
    )
    before, rows = _digest(out), len(pd.read_parquet(out))
    args = [f"pipeline.{stage}", *overrides(root, f"session={SESSION}", "overwrite=true")]
    args += ["extract.n_jobs=2", "align.plot=false"]
    seed = int(signum) * 7 + len(stage)
    code, err = _stop_at_random(args, signum, seed, (0.0, 2.5), tmp_path / "h")
    _told(code, err, signum)
    if _digest(out) != before:  # replaced: by a whole new version
        assert len(pd.read_parquet(out)) == rows
    assert not [p for p in out.parent.iterdir() if ".tmp" in p.name and code == 0]
    if stage == "align":
        _one_whole_align_set(out)


def _one_whole_align_set(out: Path) -> None:
    """The table and its report of one run: the old set (with its clocks plot) or the new one
    (``align.plot=false``: no plot), never the table of one beside the report of the other."""
    report = json.loads(out.with_name(f"{SESSION}.report.json").read_text())
    png = out.with_name(f"{SESSION}.clocks.png")
    assert (report["files"]["plot"] is not None) == png.exists()
    assert report["rows"] == len(pd.read_parquet(out))
    md = out.with_name(f"{SESSION}.report.md").read_text()
    assert ("![clock residuals]" in md) == png.exists()


def test_a_killed_export_leaves_every_version_loadable(tmp_path: Path) -> None:
    signum = signal.SIGKILL
    fx = make_run(tmp_path / "run", epochs=10)
    first = export.run(compose(fx.overrides()))["models"][0]
    target_dir = Path(first["path"]).parent
    args = ["pipeline.export", *fx.overrides(), "export.force=true"]
    code, err = _stop_at_random(args, signum, 5, (0.0, 1.0), tmp_path / "h")
    _told(code, err, signum)
    assert load_artifact(target_dir / "latest").target == first["target"]
    assert load_artifact(first["path"]).version == "v1"  # the earlier version untouched
    # The next export clears a temporary the killed one left and issues the next number.
    again = export.run(compose([*fx.overrides(), "export.force=true"]))["models"][0]
    assert again["version"] in ("v2", "v3") and not list(target_dir.glob(".tmp-*"))
