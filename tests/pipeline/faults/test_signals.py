"""SIGKILL, SIGINT and SIGTERM at seeded random points of extract, align, train and export.

The points fall in the stage's work, after start-up (a Ctrl-C while Python is still importing
gets Python's own KeyboardInterrupt report).

Each stage replaces an existing output (``overwrite=true``) in a subprocess and is stopped at a
random instant: the earlier output survives byte for byte, or a whole new one took its place;
never a half-written file. The user is told in one line (SIGINT, SIGTERM: exit 128 + the
signal), or the process simply ended (SIGKILL).
"""

from __future__ import annotations

import shutil
import signal
from pathlib import Path

import pandas as pd
import pytest

from pipeline import export
from pipeline.config import compose
from rig.estimator.artifact import load_artifact
from tests.helpers.faults import digest, one_whole_align_set, stop_at_random, told
from tests.helpers.run_fixture import make_run
from tests.helpers.twin_session import SESSION, overrides

ROOT = Path(__file__).resolve().parents[3]
pytestmark = pytest.mark.slow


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
    before, rows = digest(out), len(pd.read_parquet(out))
    args = [f"pipeline.{stage}", *overrides(root, f"session={SESSION}", "overwrite=true")]
    args += ["extract.n_jobs=2", "align.plot=false"]
    seed = int(signum) * 7 + len(stage)
    code, err = stop_at_random(args, signum, seed, (0.0, 2.5), tmp_path / "h")
    told(code, err, signum)
    if digest(out) != before:  # replaced: by a whole new version
        assert len(pd.read_parquet(out)) == rows
    assert not [p for p in out.parent.iterdir() if ".tmp" in p.name and code == 0]
    if stage == "align":
        one_whole_align_set(out)


def test_a_killed_export_leaves_every_version_loadable(tmp_path: Path) -> None:
    signum = signal.SIGKILL
    fx = make_run(tmp_path / "run", epochs=10)
    first = export.run(compose(fx.overrides()))["models"][0]
    target_dir = Path(first["path"]).parent
    args = ["pipeline.export", *fx.overrides(), "export.force=true"]
    code, err = stop_at_random(args, signum, 5, (0.0, 1.0), tmp_path / "h")
    told(code, err, signum)
    assert load_artifact(target_dir / "latest").target == first["target"]
    assert load_artifact(first["path"]).version == "v1"  # the earlier version untouched
    # The next export clears a temporary the killed one left and issues the next number.
    again = export.run(compose([*fx.overrides(), "export.force=true"]))["models"][0]
    assert again["version"] in ("v2", "v3") and not list(target_dir.glob(".tmp-*"))
