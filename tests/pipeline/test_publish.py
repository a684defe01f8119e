"""Every writer of ``models/`` publishes through one lock per target and one atomic step.

Real writers (export, calibrate's ``write_adapted``, the tactile tilt export) in real processes,
killed with SIGKILL at each step of :func:`pipeline.publish.publish_version`
(:mod:`tests.helpers.publish_child`), then the next writer of another kind in the same folder.
The export and calibrate writers run in a fork of the test process (the same writer code, a
real process the kernel kills, without a new interpreter's imports); the tactile one runs as a
command.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline import export, publish
from pipeline.calibrate import write_adapted
from pipeline.config import compose
from pipeline.tactile.tilt_fit import export_fit, load_protocol
from rig.controllers.grasp.tactile_fit import TactileFit, load_tactile_fit
from rig.estimator import LiveEstimator
from rig.estimator.artifact import list_versions, load_artifact
from tests.helpers import publish_child
from tests.helpers.publish_child import STEPS, standin_fit
from tests.helpers.run_fixture import RunFixture, make_run

ROOT = Path(__file__).resolve().parents[2]
TARGET = "theta_total_deg"
pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="Linux (renameat2, flock)")


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> RunFixture:
    """A run exported once (``v1``) and calibrated once (``v1-s9-camera``): copy before use."""
    fx = make_run(tmp_path_factory.mktemp("publish") / "fx", epochs=10)
    export.run(compose(fx.overrides()))
    write_adapted(fx.models_dir / TARGET / "v1", "s9", "camera", standin_fit(), {"rows": 0})
    return fx


def _copy(fx: RunFixture, dest: Path) -> RunFixture:
    shutil.copytree(fx.root, dest)
    return RunFixture(
        root=dest, run_dir=dest / "outputs" / fx.run, processed_dir=dest / "processed",
        reports_dir=dest / "reports", outputs_dir=dest / "outputs", models_dir=dest / "models",
        run=fx.run, features=fx.features, targets=fx.targets,
    )  # fmt: skip


def _child(writer: str, step: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tests.helpers.publish_child", writer, step, *args],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def _forked(writer: str, step: str, *args: str) -> int | None:
    """``publish_child``'s writer in a fork of this process: its exit code (-9: killed)."""
    proc = mp.get_context("fork").Process(target=publish_child.main, args=([writer, step, *args],))
    proc.start()
    proc.join(120)
    return proc.exitcode


def _temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.glob(publish.TMP_PREFIX + "*"))


# -- the one publishing step --------------------------------------------------------------------
def test_a_replaced_version_is_swapped_never_absent(tmp_path: Path) -> None:
    def write(text: str):
        return lambda tmp: (tmp / "f.txt").write_text(text)

    first = publish.publish_version(tmp_path / "t", "a", write("one"))
    inode = first.stat().st_ino
    with pytest.raises(FileExistsError, match=r"t/a: exists"):
        publish.publish_version(tmp_path / "t", "a", write("two"))
    assert (first / "f.txt").read_text() == "one"
    again = publish.publish_version(tmp_path / "t", "a", write("two"), replace=True)
    assert again == first and (again / "f.txt").read_text() == "two"
    assert again.stat().st_ino != inode  # a new folder took the name, in one swap
    assert _temporaries(tmp_path / "t") == []


def test_a_version_that_fails_its_check_is_not_published(tmp_path: Path) -> None:
    def verify(folder: Path) -> None:
        raise ValueError(f"{folder.name}: refused")

    target = tmp_path / "t"
    publish.publish_version(target, "a", lambda tmp: (tmp / "f").write_text("old"))
    with pytest.raises(ValueError, match="refused"):
        publish.publish_version(
            target, "a", lambda tmp: (tmp / "f").write_text("new"), verify, replace=True
        )
    assert (target / "a" / "f").read_text() == "old" and _temporaries(target) == []


def test_a_full_disk_inside_a_writer_names_the_version(tmp_path: Path) -> None:
    def write(tmp: Path) -> None:
        with open("/dev/full", "wb") as full:  # a real ENOSPC, as a file write raises it
            full.write(b"x" * 65536)
            full.flush()

    target = tmp_path / "t"
    publish.publish_version(target, "a", lambda tmp: (tmp / "f").write_text("old"))
    with pytest.raises(OSError, match=r"writing .*t/a: No space left on device \(nothing replaced"):
        publish.publish_version(target, "a", write, replace=True)
    assert (target / "a" / "f").read_text() == "old" and _temporaries(target) == []


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_every_writer_publishes_with_the_one_permission_rule(
    built: RunFixture, tmp_path: Path, umask: int
) -> None:
    fx = _copy(built, tmp_path / "fx")
    old = os.umask(umask)
    try:
        exported = Path(
            export.run(compose([*fx.overrides(), "export.force=true"]))["models"][0]["path"]
        )
        # From v1, exported under the default umask: copied files follow the rule too.
        base = fx.models_dir / TARGET / "v1"
        calibrated = write_adapted(base, "s8", "camera", standin_fit(), {"rows": 0})
        fit = TactileFit(-0.04, 1.0, 0.01, (0.0, 10.0), 20, "stand-in")
        tactile = Path(export_fit(fit, fx.models_dir, 0, load_protocol())["path"])
    finally:
        os.umask(old)
    modes = {p.name: p.stat().st_mode & 0o777 for p in (exported, calibrated, tactile)}
    assert set(modes.values()) == {0o777 & ~umask}, modes
    files = {f.stat().st_mode & 0o777 for p in (exported, calibrated, tactile) for f in p.iterdir()}
    assert files == {0o666 & ~umask}


# -- two writers of one target folder at once ---------------------------------------------------
def _export_many(overrides: list[str], n: int) -> None:
    for _ in range(n):
        export.run(compose([*overrides, "export.force=true"]))


def _calibrate_many(base: str, n: int) -> None:
    for _ in range(n):
        write_adapted(Path(base), "s9", "camera", standin_fit(), {"rows": 0})


@pytest.mark.slow
def test_calibrate_beside_exports_never_loses_its_temporary(
    built: RunFixture, tmp_path: Path
) -> None:
    fx = _copy(built, tmp_path / "fx")
    target = fx.models_dir / TARGET
    ctx = mp.get_context("fork")
    procs = [
        ctx.Process(target=_export_many, args=(fx.overrides(), 6)),
        ctx.Process(target=_calibrate_many, args=(str(target / "v1"), 12)),
    ]
    for p in procs:
        p.start()
    for p in procs:
        p.join(300)
    assert [p.exitcode for p in procs] == [0, 0]  # neither removed the other's temporary
    assert [n for n, _ in list_versions(target)] == list(range(1, 8))
    assert LiveEstimator.load(target / "v1-s9-camera").calibrated
    assert all(load_artifact(p) for _, p in list_versions(target))
    assert _temporaries(target) == []


# -- a writer killed at each step, then the next writer of another kind -------------------------
def _calibrated_state(target: Path) -> tuple[bool, bytes]:
    est = LiveEstimator.load(target / "v1-s9-camera")  # whole: the old one or the new one
    return est.calibrated, (target / "v1-s9-camera" / "manifest.json").read_bytes()


@pytest.mark.slow
@pytest.mark.parametrize("step", STEPS)
def test_a_calibrate_killed_at_each_step_leaves_one_whole_version(
    built: RunFixture, tmp_path: Path, step: str
) -> None:
    fx = _copy(built, tmp_path / "fx")
    target = fx.models_dir / TARGET
    before = _calibrated_state(target)
    assert _forked("calibrate", step, str(target / "v1"), "s9") == -9
    assert _temporaries(target)  # what the killed writer left: its new version or the old one
    if step != "moved-aside":  # the two-rename replace leaves no version for a moment
        assert _calibrated_state(target)[0] and (target / "v1").is_dir()
    # The next writer, an export, clears whatever it left and restores what it moved aside.
    assert (
        export.run(compose([*fx.overrides(), "export.force=true"]))["models"][0]["version"] == "v2"
    )
    assert _temporaries(target) == []
    calibrated, manifest = _calibrated_state(target)
    assert calibrated and (step in ("swapped", "published") or manifest == before[1])


# Calibrate above is killed at every step of the one publishing function all writers share; an
# export and a tilt fit are killed where their outcomes differ (a dead temporary, a whole version).
@pytest.mark.slow
@pytest.mark.parametrize("step", ["written", "published"])
def test_an_export_killed_mid_publish_leaves_every_version_loadable(
    built: RunFixture, tmp_path: Path, step: str
) -> None:
    fx = _copy(built, tmp_path / "fx")
    target = fx.models_dir / TARGET
    assert _forked("export", step, *fx.overrides(), "export.force=true") == -9
    names = [p.name for _, p in list_versions(target)]
    assert names == (["v1", "v2"] if step == "published" else ["v1"])
    assert all(load_artifact(target / n) for n in names)
    # The next writer, a calibrate, clears the dead export's temporary.
    write_adapted(target / "v1", "s9", "camera", standin_fit(), {"rows": 0})
    assert _temporaries(target) == []


@pytest.mark.slow
@pytest.mark.parametrize("step", ["written"])
def test_a_tactile_export_killed_leaves_no_temporary_to_the_next(tmp_path: Path, step: str) -> None:
    models = tmp_path / "models"
    out = _child("tactile", step, str(models), "-0.03")
    assert out.returncode == -9, out.stderr[-2000:]
    fit = TactileFit(-0.04, 1.0, 0.01, (0.0, 10.0), 20, "stand-in")
    result = export_fit(fit, models, 0, load_protocol())
    assert result["version"] == ("v2" if step == "published" else "v1")
    assert load_tactile_fit(result["path"]) == fit
    assert _temporaries(models / "tactile_tilt") == []
