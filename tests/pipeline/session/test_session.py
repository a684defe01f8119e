"""``make session``: a new mounting from its routine to a calibrated bank, apart from training."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from pipeline import calibrate, session
from pipeline.config import compose
from rig.estimator import LiveEstimator, load_all
from rig.estimator.artifact import sha256_file
from rig.interfaces import DeviceError
from tests.helpers.deployed import ROUTINE, TARGETS

pytestmark = pytest.mark.slow

#: A third of the frames (10 fps) and the fixture's 10 s routine: the path is the same.
QUICK = [*ROUTINE, "rig.camera.fps=10", "rig.seed=9", "capture.progress=false",
         "extract.progress=false", "align.plot=false"]  # fmt: skip


@pytest.fixture
def place(shared_deployed, tmp_path: Path) -> dict[str, Path]:
    """The shared models copied (a session writes its bank beside them), and empty training
    and session folders."""
    models = tmp_path / "models"
    shutil.copytree(shared_deployed["models"], models)
    for d in ("raw", "processed", "sessions"):
        (tmp_path / d).mkdir()
    return {"root": tmp_path, "models": models}


def _args(place: dict[str, Path], name: str, labels: str, *extra: str) -> list[str]:
    root = place["root"]
    return [
        f"paths.models={place['models']}", f"paths.raw={root / 'raw'}",
        f"paths.interim={root / 'interim'}", f"paths.processed={root / 'processed'}",
        f"paths.sessions={root / 'sessions'}", f"session={name}", f"labels={labels}",
        *QUICK, *extra,
    ]  # fmt: skip


def _tree(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if not p.name.endswith(".lock"))


def test_a_session_records_its_routine_and_writes_the_calibrated_bank(place) -> None:
    summary = session.run(compose(_args(place, "day1", "camera")))
    folder = place["root"] / "sessions" / "day1"
    assert summary["out_dir"] == str(folder) and (folder / "day1-routine.mcap").is_file()
    rows = pd.read_parquet(folder / "day1-routine.parquet")
    # Only the routine and the short rest after it were recorded and extracted.
    assert set(rows["phase"]) == {"rest[0]", "calibrate[1]", "rest[2]"}
    tail = rows.loc[rows["phase"] == "rest[2]", "t_s"]
    assert tail.max() - tail.min() < session.ROUTINE_TAIL_S + 1.5  # its hold and the rest
    assert rows["label_ok"].mean() > 0.5
    report = json.loads((folder / session.REPORT).read_text())
    assert report["targets"] == json.loads(json.dumps(summary["targets"]))
    for target in TARGETS:
        t = summary["targets"][target]
        path = Path(t["path"])
        assert path == place["models"] / target / "v1-day1-camera" and t["base"] == "v1"
        assert t["manifest_sha256"] == sha256_file(path / "manifest.json")
        est = LiveEstimator.load(path)
        block = est.artifact.meta["session_calibration"]
        assert est.calibrated and block["session"] == "day1" and block["labels"] == "camera"
        assert block["routine"]["processed_file"] == str(folder / "day1-routine.parquet")
        assert 0.8 <= t["held_out_coverage"] <= 1.0
    # The bank the rig loads for the session is the one the report names, file for file.
    bank = load_all(place["models"], session="day1", labels="camera")
    for target, v in bank.versions().items():
        t = summary["targets"][target]
        assert (v["path"], v["manifest_sha256"]) == (t["path"], t["manifest_sha256"])
    # Nothing reached the training sessions, and no temporary is left.
    assert _tree(place["root"] / "raw") == [] and _tree(place["root"] / "processed") == []
    assert [p.name for p in (place["root"] / "sessions").iterdir() if p.is_dir()] == ["day1"]
    text = session.format_summary(summary)
    assert "session day1 (labels: camera)" in text and "v1 -> v1-day1-camera" in text
    assert "routine rms" in text and "held-out bins" in text and "after the routine's end" in text
    assert f'load_all("{place["models"]}", session="day1", labels="camera")' in text

    # Again under the same name: refused, nothing replaced; overwrite=true calibrates again.
    before = {p: p.stat().st_mtime_ns for p in folder.rglob("*")}
    with pytest.raises(session.SessionError, match=r"day1: already calibrated .*overwrite=true"):
        session.run(compose(_args(place, "day1", "none")))
    assert {p: p.stat().st_mtime_ns for p in folder.rglob("*")} == before
    assert not (place["models"] / TARGETS[0] / "v1-day1-none").exists()


def test_a_camera_free_session_says_it_identified_only_the_rest_and_decodes_no_image(
    place,
) -> None:
    summary = session.run(compose(_args(place, "day2", "none")))
    folder = place["root"] / "sessions" / "day2"
    markers = pd.read_parquet(folder / "interim" / "day2-routine" / "markers.parquet")
    assert not markers["label_ok"].any() and markers["theta_total_deg"].isna().all()
    text = session.format_summary(summary)
    assert "identified the rest pose only" in text
    for target in TARGETS:
        t = summary["targets"][target]
        assert "rest pose only" in t["identified"] and t["held_out_coverage"] is None
        assert LiveEstimator.load(t["path"]).calibrated


def test_a_protocol_after_the_routine_is_recorded_and_aligned_whole(place) -> None:
    args = _args(place, "day3", "none", "protocol=sweep", "record_protocol=true",
                 "protocol.phases.1.step_deg=60")  # fmt: skip
    summary = session.run(compose(args))
    folder = place["root"] / "sessions" / "day3"
    table = pd.read_parquet(folder / "day3.parquet")
    assert summary["protocol"]["processed_file"] == str(folder / "day3.parquet")
    assert (
        "calibrate[1]" not in set(table["phase"]) and table["phase"].str.startswith("sweep").any()
    )
    assert json.loads((folder / session.REPORT).read_text())["protocol"]["name"] == "sweep"
    assert "then sweep:" in session.format_summary(summary)
    # Promoted explicitly, it becomes a training session; not before.
    assert _tree(place["root"] / "processed") == []
    out = session.run(compose([*args, "promote=true"]))
    assert (place["root"] / "processed" / "day3.parquet").read_bytes() == (
        folder / "day3.parquet"
    ).read_bytes()
    assert (place["root"] / "raw" / "day3.mcap").is_file()
    assert "promoted to a training session" in session.format_summary(out)
    with pytest.raises(session.SessionError, match="day3: already a training session"):
        session.run(compose([*args, "promote=true"]))


def _nothing_written(place, name: str, models_before: list[str]) -> None:
    sessions = place["root"] / "sessions"
    assert not (sessions / name).exists()
    assert [p.name for p in sessions.iterdir() if not p.name.endswith(".lock")] == []
    assert _tree(place["models"]) == models_before


def test_a_training_session_name_is_refused(place) -> None:
    (place["root"] / "processed" / "twin-s7.parquet").write_bytes(b"")
    before = _tree(place["models"])
    with pytest.raises(session.SessionError, match="twin-s7: already a training session"):
        session.run(compose(_args(place, "twin-s7", "camera")))
    _nothing_written(place, "twin-s7", before)


def test_a_routine_with_the_markers_occluded_is_refused(place) -> None:
    # A killed run's staging folder (its pid gone) is removed by the next run.
    (place["root"] / "sessions" / ".tmp-dark-999999999").mkdir()
    before = _tree(place["models"])
    args = _args(place, "dark", "camera", "rig.twin.camera.occlusion_probability=1.0")
    with pytest.raises(session.SessionError, match=r"dark: only .* camera labels .*occluded"):
        session.run(compose(args))
    _nothing_written(place, "dark", before)


def test_a_routine_table_the_rig_cannot_have_made_is_refused_at_the_door(
    place, monkeypatch
) -> None:
    # The routine's table is aligned in memory: it meets the door calibrate's read has.
    real = calibrate.routine_table

    def with_a_nan(*args, **kwargs):
        table = real(*args, **kwargs)
        table["rows"].loc[table["rows"].index[7], "flexor_mm"] = float("nan")
        return table

    monkeypatch.setattr(calibrate, "routine_table", with_a_nan)
    before = _tree(place["models"])
    with pytest.raises(session.SessionError, match=r"^nan1: .*flexor_mm.*NaN.*nothing was written"):
        session.run(compose(_args(place, "nan1", "camera")))
    _nothing_written(place, "nan1", before)


def _failing_rigs(monkeypatch, which: int) -> None:
    """Rig number ``which`` (1: the routine's, 2: the protocol's) that capture makes is the twin
    with a fault injected: its motor bus stops answering 4 s in."""
    from pipeline import capture

    real, made = capture.make_rig, []

    def make_rig(rig_cfg):
        rig = real(rig_cfg)
        made.append(rig)
        if len(made) != which:
            return rig
        read = rig.motors.read_state

        def read_state():
            if rig.clock.now_ns() > 4_000_000_000:
                raise DeviceError("motor 1 (flexor): no status packet")
            return read()

        rig.motors.read_state = read_state
        return rig

    monkeypatch.setattr(capture, "make_rig", make_rig)


def test_a_rig_that_fails_during_the_routine_writes_nothing(place, monkeypatch) -> None:
    """A rig that fails mid-routine: one line naming the session, and nothing kept."""
    _failing_rigs(monkeypatch, 1)
    before = _tree(place["models"])
    with pytest.raises(session.SessionError, match="fail: the rig failed during the routine"):
        session.run(compose(_args(place, "fail", "camera")))
    _nothing_written(place, "fail", before)


def test_a_rig_that_fails_during_the_protocol_keeps_the_bank(place, monkeypatch) -> None:
    _failing_rigs(monkeypatch, 2)
    args = _args(place, "late", "none", "protocol=sweep", "record_protocol=true")
    with pytest.raises(session.SessionError, match=r"late: the rig failed during the protocol .*"
                       r"the calibrated bank and the routine are kept") as info:  # fmt: skip
        session.run(compose(args))
    folder = place["root"] / "sessions" / "late"
    assert str(folder / "late.mcap.partial") in str(info.value)
    assert (folder / "late-routine.parquet").is_file() and not (folder / "late.parquet").exists()
    for target in TARGETS:
        assert LiveEstimator.load(place["models"] / target / "v1-late-none").calibrated


def test_the_command_line_refuses_in_one_line(place) -> None:
    (place["root"] / "raw" / "taken.mcap").write_bytes(b"")
    args = _args(place, "taken", "camera")
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.session", *args],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [
        f"error: taken: already a training session ({place['root'] / 'raw' / 'taken.mcap'}); "
        "choose another name for the new mounting"
    ]
