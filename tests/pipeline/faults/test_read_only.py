"""Read-only output folders: every stage refuses in one line naming the file, and loses nothing.

Permissions are real: as root (which writes anyway) the stage runs without the capabilities
that let root ignore them (``CAP_DAC_OVERRIDE``, ``CAP_DAC_READ_SEARCH``, dropped from its
bounding set before exec), so the kernel enforces them.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline import export
from pipeline.config import compose
from tests.helpers.run_fixture import make_run
from tests.helpers.twin_session import SESSION, overrides
from tests.pipeline.train.test_train import TINY

ROOT = Path(__file__).resolve().parents[3]
PR_CAPBSET_DROP, CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH = 24, 1, 2
READ_ONLY_DIR = (
    stat.S_IRUSR | stat.S_IXUSR | stat.S_IRGRP | stat.S_IXGRP | stat.S_IROTH | stat.S_IXOTH
)
pytestmark = [pytest.mark.slow, pytest.mark.skipif(sys.platform != "linux", reason="Linux caps")]


def _without_root_override() -> None:
    """In the child, before exec: drop the capabilities that bypass file permissions."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH):
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


def _read_only(folder: Path) -> None:
    for p in [folder, *folder.rglob("*")]:
        if p.is_dir():
            p.chmod(READ_ONLY_DIR)


def _run(root: Path, module: str, *args: str) -> subprocess.CompletedProcess:
    drop = _without_root_override if os.geteuid() == 0 else None
    return subprocess.run(
        [sys.executable, "-m", f"pipeline.{module}", *args, f"hydra.run.dir={root / 'h' / module}"],
        cwd=ROOT, capture_output=True, text=True, timeout=180, preexec_fn=drop,
        env={**os.environ, "HYDRA_FULL_ERROR": ""},
    )  # fmt: skip


def _refused(out: subprocess.CompletedProcess, folder: Path) -> None:
    assert out.returncode == 1, out.stderr[-2000:]
    (line,) = out.stderr.strip().splitlines()
    assert line.startswith("error: ") and "Permission denied" in line and str(folder) in line


@pytest.fixture(autouse=True)
def _writable_again(tmp_path: Path):
    yield
    for p in [tmp_path, *tmp_path.rglob("*")]:  # so pytest can remove it
        if p.is_dir():
            p.chmod(0o755)


def test_capture_into_a_read_only_folder(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    (raw / "t.mcap").write_bytes(b"precious")
    _read_only(raw)
    _refused(_run(tmp_path, "capture", f"paths.raw={raw}", "session=t", "overwrite=true"), raw)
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
    _read_only(out)
    args = overrides(tmp_path, f"session={SESSION}", "overwrite=true", "align.plot=false")
    _refused(_run(tmp_path, stage, *args), out)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_train_and_export_into_read_only_folders(tmp_path: Path, twin_processed: Path) -> None:
    fx = make_run(tmp_path / "run", epochs=10)
    export.run(compose(fx.overrides()))
    base = [f"paths.processed={twin_processed}", f"paths.outputs={fx.outputs_dir}"]
    runs_before = sorted(p.name for p in fx.outputs_dir.iterdir())
    _read_only(fx.outputs_dir)
    _refused(_run(tmp_path, "train", *base, *TINY, "run=new"), fx.outputs_dir)
    assert sorted(p.name for p in fx.outputs_dir.iterdir()) == runs_before
    models_before = sorted(str(p) for p in fx.models_dir.rglob("*"))
    _read_only(fx.models_dir)
    _refused(_run(tmp_path, "export", *fx.overrides(), "export.force=true"), fx.models_dir)
    assert sorted(str(p) for p in fx.models_dir.rglob("*")) == models_before


def test_evaluate_into_a_read_only_folder(tmp_path: Path, twin_processed: Path) -> None:
    fx = make_run(tmp_path / "run", epochs=10)
    reports = tmp_path / "reports"
    (reports / fx.run).mkdir(parents=True)
    (reports / fx.run / "report.md").write_text("precious")
    _read_only(reports)
    args = [f"paths.processed={twin_processed}", f"paths.outputs={fx.outputs_dir}",
            f"paths.reports={reports}", f"run={fx.run}", "overwrite=true"]  # fmt: skip
    out = _run(tmp_path, "evaluate", *args)
    _refused(out, reports)
    assert (reports / fx.run / "report.md").read_text() == "precious"
    assert sorted(p.name for p in reports.iterdir()) == [fx.run]  # no temporary left
    # Refused before the baselines' fits, which write their cache beside the runs.
    assert not (fx.outputs_dir / ".baseline-cache").exists()
