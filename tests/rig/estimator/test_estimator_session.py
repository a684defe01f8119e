"""A session's calibrated bank: ``load_all(session=...)``, its refusals, the uncalibrated mark and
the versions every report records."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rig.estimator import Estimate, LiveEstimator, UncalibratedEstimate, load_all
from rig.estimator.artifact import ArtifactError, sha256_file
from tests.helpers.shipped_models import FIT_ON, PARTIAL, SESSION, TARGETS


@pytest.fixture(scope="module")
def models(shipped_models: Path) -> Path:
    return shipped_models / "models"


@pytest.fixture(scope="module")
def feats(twin_processed: Path, models: Path) -> dict[str, float]:
    """One labelled row of the fitted session, inside every target's range."""
    bank = load_all(models)
    rows = pd.read_parquet(twin_processed / f"{FIT_ON}.parquet")
    for i in range(0, len(rows), 17):
        f = {n: float(rows[n].iloc[i]) for n in bank.inputs}
        if all(e.valid for e in bank.estimate(**f).values()):
            return f
    raise AssertionError("no row inside every target's range")


def test_a_session_bank_loads_each_targets_calibrated_version(models: Path, feats) -> None:
    bank = load_all(models, session=SESSION)
    assert sorted(bank.targets) == sorted(TARGETS) and bank.uncalibrated == ()
    got = bank.estimate(**feats)
    for t in TARGETS:
        est = bank[t]
        assert est.version == f"v1-{SESSION}-camera" and est.calibrated
        alone = LiveEstimator.load(models / t / f"v1-{SESSION}-camera").estimate(**feats)
        assert got[t].valid and not got[t].uncalibrated
        np.testing.assert_allclose(got[t][:2], alone[:2], rtol=1e-9, atol=1e-9)
    # The base bank is unchanged by the calibrated folders beside it, and differs from them.
    base = load_all(models)
    assert {base[t].version for t in TARGETS} == {"v1"}
    moved = [t for t in TARGETS if base.estimate(**feats)[t].value != got[t].value]
    assert moved


def test_versions_record_folders_hashes_and_sessions(models: Path) -> None:
    v = load_all(models, session=SESSION).versions()
    assert sorted(v) == sorted(TARGETS)
    for t, row in v.items():
        folder = models / t / f"v1-{SESSION}-camera"
        assert row == {
            "path": str(folder),
            "version": folder.name,
            "manifest_sha256": sha256_file(folder / "manifest.json"),
            "session": SESSION,
            "labels": "camera",
        }
    base = load_all(models).versions()["force_n"]
    assert (base["version"], base["session"], base["labels"]) == ("v1", None, None)
    json.dumps(v)  # what a report writes


def test_the_newest_calibrated_base_wins(models: Path, tmp_path: Path) -> None:
    root = tmp_path / "models"
    shutil.copytree(models, root)
    t = "theta_pip_deg"
    # A second base version and its calibration, as export and calibrate would write them.
    from pipeline.calibrate import write_adapted

    meta = json.loads((root / t / f"v1-{SESSION}-camera" / "model.json").read_text())
    cal = meta["session_calibration"]
    shutil.copytree(root / t / "v1", root / t / "v2")
    m2 = json.loads((root / t / "v2" / "model.json").read_text())
    m2["version"] = "v2"
    (root / t / "v2" / "model.json").write_text(json.dumps(m2))
    from rig.estimator.artifact import write_manifest

    write_manifest(root / t / "v2")
    write_adapted(root / t / "v2", SESSION, "camera", cal["fit"], cal["routine"])
    bank = load_all(root, session=SESSION)
    assert bank[t].version == f"v2-{SESSION}-camera"
    assert bank["theta_dip_deg"].version == f"v1-{SESSION}-camera"


def test_a_target_without_a_calibration_is_refused_by_name(models: Path) -> None:
    with pytest.raises(ArtifactError, match=rf"force_n: .*session '{PARTIAL}'") as err:
        load_all(models, session=PARTIAL)
    assert "allow_uncalibrated=True" in str(err.value) and "\n" not in str(err.value)


def test_a_session_without_any_calibration_is_one_line_naming_it(models: Path) -> None:
    for session, labels in (("no-such-session", "camera"), (SESSION, "none")):
        with pytest.raises(ArtifactError) as err:
            load_all(models, session=session, labels=labels)
        text = str(err.value)
        assert f"session {session!r}" in text and "\n" not in text
        assert f"{SESSION}-camera" in text  # what is there instead


def test_allow_uncalibrated_marks_every_estimate_of_that_target(models: Path, feats) -> None:
    bank = load_all(models, session=PARTIAL, allow_uncalibrated=True)
    assert bank.uncalibrated == ("force_n",)
    assert bank["force_n"].version == "v1" and bank.versions()["force_n"]["session"] is None
    base_force = LiveEstimator.load(models / "force_n" / "v1")
    arrays = {n: np.full(3, v) for n, v in feats.items()}
    nan = {**feats, "flexor_mm": math.nan}
    for r in (
        bank.estimate(**feats),
        bank.estimate(**arrays),
        bank.estimate(**nan),
        bank.estimate(age_s=1.0, **feats),
        bank.step(0.0),  # not zeroed: invalid, still marked
    ):
        assert type(r["force_n"]) is UncalibratedEstimate and r["force_n"].uncalibrated
        for t in TARGETS[:4]:
            assert type(r[t]) is Estimate and not r[t].uncalibrated
    one = bank["force_n"].estimate(**feats)
    assert one.uncalibrated and one == base_force.estimate(**feats)
    assert not base_force.estimate(**feats).uncalibrated


def test_the_loop_runs_a_sessions_calibrated_versions_and_records_them(models: Path) -> None:
    from rig.config import default_rig
    from rig.controllers.feedback.loop import EstimatorLoop
    from rig.twin import make_twin_rig

    cfg = default_rig()

    def loop_of(estimators: dict, **kw: object) -> EstimatorLoop:
        return EstimatorLoop(cfg, estimators, rig=make_twin_rig(cfg), **kw)  # type: ignore[arg-type]

    base = {
        "total": LiveEstimator.load(models / "theta_total_deg" / "latest", stale_after_s=0.3),
        "force": LiveEstimator.load(models / "force_n" / "latest"),
    }
    loop = loop_of(dict(base), session=SESSION)
    assert loop.estimators["total"].version == f"v1-{SESSION}-camera"
    assert loop.estimators["total"].stale_after_s == 0.3  # the caller's rules kept
    assert (
        loop.estimators["force"].front_end is loop.front_end is loop.estimators["total"].front_end
    )
    v = loop.versions()
    assert v == load_all(models, ["theta_total_deg", "force_n"], session=SESSION).versions()
    # Given the session's own models, the loop keeps them (not loaded and verified again).
    again = loop_of(dict(loop.estimators), session=SESSION)
    assert all(again.estimators[k] is loop.estimators[k] for k in base)
    with pytest.raises(ArtifactError, match="force_n"):
        loop_of(dict(base), session=PARTIAL)
    loop = loop_of(dict(base), session=PARTIAL, allow_uncalibrated=True)
    assert loop.estimators["force"].uncalibrated and loop.versions()["force_n"]["session"] is None
    assert loop_of(dict(base)).versions()["theta_total_deg"]["version"] == "v1"


def test_the_live_view_runs_the_sessions_bank_and_its_status_names_it(
    models: Path, caplog: pytest.LogCaptureFixture
) -> None:
    import logging

    from pipeline.config import compose, validate_config
    from pipeline.live import LiveView
    from pipeline.live.estimates import StreamEstimator, load_models

    bank = load_models(models, SESSION)
    assert bank is not None and bank.versions() == load_all(models, session=SESSION).versions()
    partial = load_models(models, PARTIAL)
    assert partial is not None and partial.uncalibrated == ("force_n",)
    with caplog.at_level(logging.INFO, logger="pipeline.live.estimates"):
        fresh = load_models(models, "being-recorded")
    assert fresh is not None and {fresh[t].version for t in TARGETS} == {"v1"}
    assert any("being-recorded" in r.getMessage() for r in caplog.records)
    live = validate_config(compose(["live.enabled=true"])).live
    view = LiveView(live, estimator=StreamEstimator(bank))
    assert view.stats["models"] == bank.versions()
