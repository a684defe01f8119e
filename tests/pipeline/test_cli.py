"""Every error a user can cause from the command line: one ``error:`` line and a non-zero exit.

In-process rows run the stage's real ``run`` behind :func:`pipeline.cli.run_cli` and
:func:`pipeline.cli.user_errors` with the real Hydra compose; the subprocess rows run the real
entry points (``python -m pipeline.<stage>``), as a user does.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline import align, capture, export, extract, train
from pipeline.cli import run_cli, user_errors
from pipeline.config import compose
from pipeline.recording import RecordingWriter

ROOT = Path(__file__).resolve().parents[2]

#: (stage, overrides, the message's start, exit status); ``{t}`` is a fresh folder.
TABLE = [
    (
        capture,
        ["rig.seed=abc"],
        "error: Error merging override rig.seed=abc - rig.seed: Value 'abc'",
        2,
    ),
    (capture, ["foo=1"], "error: Could not override 'foo'; To append to your config use +foo=1", 2),
    (capture, ["rig=nope"], "error: In 'config': Could not find 'rig/nope'; Available options", 2),
    (capture, ["rig.seed=[1"], "error: override 'rig.seed=[1': no viable alternative", 2),
    (capture, ["rig.seed=-5", "paths.raw={t}"], "error: rig.seed: must be >= 0, got -5", 1),
    (capture, ["session=../x", "paths.raw={t}"], "error: session: '../x' is not a plain file", 1),
    (
        extract,
        ["extract.n_jobs=0", "paths.raw={t}"],
        "error: extract.n_jobs: must be >= 1, got 0",
        1,
    ),
    (
        extract,
        ["paths.raw={t}/nonexistent"],
        "error: paths.raw: {t}/nonexistent is not a folder",
        1,
    ),
    (extract, ["paths.raw={t}/none"], "error: paths.raw: {t}/none holds no recordings", 1),
    (
        extract,  # a hue range written backwards: it would label no frame
        ["markers.mcp.hue=[70,50]", "paths.raw={t}"],
        "error: markers.mcp.hue: [70, 50] spans 160 of 180 hues",
        1,
    ),
    (extract, ["paths.raw={t}", "session=nope"], "error: nope: no recording {t}/nope.mcap", 1),
    (align, ["paths.raw={t}", "session=nope"], "error: nope: no recording {t}/nope.mcap", 1),
    (extract, ["paths.raw={t}", "session=zero"], "error: zero: {t}/zero.mcap: empty file (0 b", 1),
    (
        align,
        ["paths.raw={t}", "paths.interim={t}", "session=tiny"],
        "error: tiny: {t}/tiny/markers.parquet: not a readable parquet file",
        1,
    ),
    (
        train,
        ["paths.processed={t}/none", "paths.outputs={t}/outputs"],
        "error: {t}/none: no processed sessions",
        1,
    ),
    (export, ["paths.outputs={t}"], "error: {t}: no training runs", 1),
]


def _ids(row) -> str:
    return f"{row[0].__name__.rsplit('.', 1)[-1]}:{' '.join(row[1])}"


@pytest.mark.parametrize(("stage", "args", "message", "code"), TABLE, ids=[_ids(r) for r in TABLE])
def test_one_line_and_an_exit_status(stage, args, message, code, tmp_path, capsys) -> None:
    (tmp_path / "none").mkdir()
    (tmp_path / "zero.mcap").write_bytes(b"")
    with RecordingWriter(tmp_path / "tiny.mcap", session="tiny") as w:  # a real, short one
        w.write_event(1, "info", "start")
    (tmp_path / "tiny").mkdir()
    (tmp_path / "tiny" / "markers.parquet").write_bytes(b"")  # a 0-byte markers file
    args = [a.format(t=tmp_path) for a in args]
    with pytest.raises(SystemExit) as info:
        run_cli(lambda: user_errors(stage.run)(compose(args)), args)
    err = capsys.readouterr().err
    assert info.value.code == code
    assert err.startswith(message.format(t=tmp_path)), err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def _cli(tmp_path: Path, module: str, *args: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", f"pipeline.{module}", *args, f"hydra.run.dir={tmp_path / 'h'}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "HYDRA_FULL_ERROR": "", **env},
        timeout=120,
    )


@pytest.mark.slow
def test_the_real_entry_points(tmp_path: Path) -> None:
    # A missing folder once printed its message and exited 0.
    out = _cli(tmp_path, "extract", f"paths.raw={tmp_path}/nonexistent")
    assert out.returncode == 1 and out.stderr.strip().splitlines() == [
        f"error: paths.raw: {tmp_path}/nonexistent is not a folder (no recordings there)"
    ]
    # The hardware rig with nothing attached: the cause in one line, and no partial left.
    out = _cli(tmp_path, "capture", "rig=hardware", f"paths.raw={tmp_path}", "session=h")
    assert out.returncode == 1, out.stderr
    (line,) = out.stderr.strip().splitlines()
    assert line.startswith("error: ") and "Kinect" in line
    assert not list(tmp_path.glob("h.mcap*partial")) and not (tmp_path / "h.mcap").exists()
    assert not (tmp_path / "h.mcap.lock").exists()  # nor the session's lock file
    out = _cli(tmp_path, "capture", "foo=1")
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1


@pytest.mark.slow
@pytest.mark.parametrize("how", ["debug=true", "HYDRA_FULL_ERROR=1"])
def test_debug_shows_the_traceback(tmp_path: Path, how: str) -> None:
    args, env = ([how], {}) if how.startswith("debug") else ([], {"HYDRA_FULL_ERROR": "1"})
    out = _cli(tmp_path, "capture", "rig.seed=-5", f"paths.raw={tmp_path}", *args, **env)
    assert out.returncode == 1
    assert "Traceback" in out.stderr and "rig.seed: must be >= 0, got -5" in out.stderr


def test_an_interrupt_after_the_task_is_one_line_and_130(capsys) -> None:
    # A Ctrl-C that lands after the stage's work (Hydra's teardown, pools shutting down).
    def main() -> None:
        raise KeyboardInterrupt

    with pytest.raises(SystemExit) as info:
        run_cli(main, [])
    assert info.value.code == 130
    assert capsys.readouterr().err == "error: interrupted (SIGINT)\n"


def test_an_interrupt_inside_a_string_exec_still_exits_130() -> None:
    # CPython marks such an interrupt unhandled even once caught, and a ``python -m`` process
    # so marked died by SIGINT (-2) after printing its one line.
    out = subprocess.run(
        [sys.executable, "-m", "tests.helpers.interrupted_child"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert (out.returncode, out.stderr) == (130, "error: interrupted (SIGINT)\n")


#: Runs a stage's command as ``python -m`` does, counting Hydra's composes of the config.
COUNT_COMPOSES = """
import atexit, runpy, sys
from hydra._internal.hydra import Hydra
real, calls = Hydra.compose_config, []
def counted(self, *args, **kwargs):
    calls.append(kwargs.get("run_mode"))
    return real(self, *args, **kwargs)
Hydra.compose_config = counted
atexit.register(lambda: print("composes:", len(calls), file=sys.stderr))
sys.argv = ["pipeline.export", *sys.argv[1:]]
runpy.run_module("pipeline.export", run_name="__main__", alter_sys=True)
"""


@pytest.mark.slow
def test_one_job_composes_the_config_once(tmp_path: Path) -> None:
    # Hydra composes once to read hydra.mode and again to run; the first is skipped, so a
    # stage starts on one compose, and its errors are still one line.
    def export(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-c", COUNT_COMPOSES, *args, f"hydra.run.dir={tmp_path / 'h'}"],
            cwd=ROOT, capture_output=True, text=True, timeout=120,
            env={**os.environ, "HYDRA_FULL_ERROR": ""},
        )  # fmt: skip

    out = export(f"paths.outputs={tmp_path}")
    assert out.returncode == 1
    lines = out.stderr.splitlines()
    assert lines[0].startswith(f"error: {tmp_path}: no training runs") and lines[1:] == [
        "composes: 1"
    ]
    out = export("export.nope=1")  # a compose error: still one line, exit 2
    assert out.returncode == 2 and out.stderr.splitlines()[1:] == ["composes: 1"]
    assert out.stderr.startswith("error: Could not override 'export.nope'")
    # The skipped compose could only have said "no mode": configs/ sets none.
    assert compose([], return_hydra_config=True).hydra.mode is None
