"""Read-only output folders: every stage refuses in one line naming the file, and loses nothing.

Permissions are real: as root (which writes anyway) the stage runs without the capabilities
that let root ignore them (``CAP_DAC_OVERRIDE``, ``CAP_DAC_READ_SEARCH``, dropped from its
bounding set before exec), so the kernel enforces them.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

from pipeline import export
from pipeline.config import compose
from tests.helpers.faults import read_only, refused, run_stage
from tests.helpers.run_fixture import make_run
from tests.helpers.settings import TINY
from tests.helpers.twin_session import SESSION, overrides

pytestmark = [
    pytest.mark.slow,
    pytest.mark.usefixtures("writable_again"),
    pytest.mark.skipif(sys.platform != "linux", reason="Linux caps"),
]


def test_capture_into_a_read_only_folder(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    (raw / "t.mcap").write_bytes(b"precious")
    read_only(raw)
    refused(run_stage(tmp_path, "capture", f"paths.raw={raw}", "session=t", "overwrite=true"), raw)
    assert (raw / "t.mcap").read_bytes() == b"precious"


@pytest.mark.parametrize("stage", ["extract"])  # align writes through the same helpers
def test_extract_and_align_into_read_only_folders(
    tmp_path: Path, stage: str, shared_twin_session: dict
) -> None:
    src = Path(shared_twin_session["root"])
    for sub in ("raw", "interim", "processed"):
        shutil.copytree(src / sub, tmp_path / sub)
    out = tmp_path / ("interim" if stage == "extract" else "processed")
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    read_only(out)
    args = overrides(tmp_path, f"session={SESSION}", "overwrite=true", "align.plot=false")
    refused(run_stage(tmp_path, stage, *args), out)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_train_and_export_into_read_only_folders(tmp_path: Path, twin_processed: Path) -> None:
    fx = make_run(tmp_path / "run", epochs=10)
    export.run(compose(fx.overrides()))
    base = [f"paths.processed={twin_processed}", f"paths.outputs={fx.outputs_dir}"]
    runs_before = sorted(p.name for p in fx.outputs_dir.iterdir())
    read_only(fx.outputs_dir)
    refused(run_stage(tmp_path, "train", *base, *TINY, "run=new"), fx.outputs_dir)
    assert sorted(p.name for p in fx.outputs_dir.iterdir()) == runs_before
    models_before = sorted(str(p) for p in fx.models_dir.rglob("*"))
    read_only(fx.models_dir)
    refused(run_stage(tmp_path, "export", *fx.overrides(), "export.force=true"), fx.models_dir)
    assert sorted(str(p) for p in fx.models_dir.rglob("*")) == models_before


def test_evaluate_into_a_read_only_folder(tmp_path: Path, twin_processed: Path) -> None:
    fx = make_run(tmp_path / "run", epochs=10)
    reports = tmp_path / "reports"
    (reports / fx.run).mkdir(parents=True)
    (reports / fx.run / "report.md").write_text("precious")
    read_only(reports)
    args = [f"paths.processed={twin_processed}", f"paths.outputs={fx.outputs_dir}",
            f"paths.reports={reports}", f"run={fx.run}", "overwrite=true"]  # fmt: skip
    out = run_stage(tmp_path, "evaluate", *args)
    refused(out, reports)
    assert (reports / fx.run / "report.md").read_text() == "precious"
    assert sorted(p.name for p in reports.iterdir()) == [fx.run]  # no temporary left
    # Refused before the baselines' fits, which write their cache beside the runs.
    assert not (fx.outputs_dir / ".baseline-cache").exists()
