"""``pipeline.calibrate labels=touch`` on a twin session that began with the touch routine."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline import calibrate
from pipeline.calibrate import CalibrateError
from pipeline.calibrate.touch import touch_data, touch_routine_rows
from pipeline.capture.protocols import build_timeline
from pipeline.config import compose, validate_config
from pipeline.dataset import processed_path, write_processed
from pipeline.dataset.twin import twin_session
from rig.estimator import LiveEstimator
from rig.estimator.artifact import MODEL_JSON, list_versions
from rig.estimator.manifest import write_manifest
from rig.touch_calibration import TouchError
from tests.helpers.shipped_models import TARGETS, stand_in_prior

TOUCH = ["protocol.calibrate=true", "protocol.touch=true"]
SHORT = [*TOUCH, "protocol.phases.1.step_deg=120", "protocol.phases.1.cycles=1"]
#: The span of each target's stand-in prior (the rig's operating ranges; force up to 3 N).
SPANS = {
    "theta_total_deg": (0.0, 120.0), "theta_dip_deg": (0.0, 70.0),
    "theta_pip_deg": (0.0, 65.0), "theta_mcp_deg": (0.0, 80.0), "force_n": (0.0, 3.0),
}  # fmt: skip


@pytest.fixture(scope="module")
def touched(shipped_models: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The shipped models with a stand-in session prior, and one touch session processed."""
    root = tmp_path_factory.mktemp("touch")
    models = root / "models"
    shutil.copytree(shipped_models / "models", models)
    for target in TARGETS:
        base = list_versions(models / target)[-1][1]
        meta = json.loads((base / MODEL_JSON).read_text())
        meta["session_calibration_prior"] = stand_in_prior(*SPANS[target]).to_json()
        (base / MODEL_JSON).write_text(json.dumps(meta))
        write_manifest(base)
    df = twin_session(5, "sweep", session="bench-t", overrides=SHORT)
    write_processed(df, processed_path(root / "processed", "bench-t"))
    estimators = {t: LiveEstimator.load(list_versions(models / t)[-1][1]) for t in TARGETS[:4]}
    return {"root": root, "models": models, "df": df, "estimators": estimators}


def _cfg(touched: dict, session: str, *more: str):
    root = touched["root"]
    return validate_config(compose([
        f"paths.processed={root / 'processed'}", f"paths.raw={root / 'raw'}",
        f"paths.reports={root / 'reports'}", f"paths.models={touched['models']}",
        f"session={session}", "labels=touch", *more,
    ]))  # fmt: skip


def test_the_routine_touches_each_posture_within_30_s_and_names_its_phases_touch():
    cfg = validate_config(compose(["protocol=sweep", *TOUCH]))
    tl = build_timeline(cfg.protocol, cfg.rig.finger, 0, cfg.rig.stage)
    touches = [s for s in tl.segments if s.kind == "touch"]
    assert len(touches) == len(cfg.protocol.touch_total_deg)
    assert touches[-1].end_s <= 30.0
    assert tl.segments[0].kind == "rest"


def test_a_touch_session_loads_the_tip_lightly_and_calibrates_every_target(touched):
    df = touched["df"]
    touch = df[df["phase"].astype(str).str.startswith("touch[")]
    # Each touch met the pad, and no touch loaded the tip past 0.5 N.
    peaks = touch.groupby("phase")["true_force_n"].max()
    assert (peaks > 0.1).all() and (peaks <= 0.5).all()
    summary = calibrate.run(_cfg(touched, "bench-t"))
    assert set(summary["targets"]) == set(TARGETS)
    for t in summary["targets"].values():
        meta = json.loads((Path(t["path"]) / MODEL_JSON).read_text())
        assert t["version"].endswith("-bench-t-touch")
        assert meta["session_calibration"]["fit"]["labels"] == "touch"
    pip = summary["targets"]["theta_pip_deg"]
    assert "4 touches through the kinematics" in pip["identified"]


def _faulty(df: pd.DataFrame, fault: str) -> pd.DataFrame:
    df = df.copy()
    phase = df["phase"].astype(str)
    if fault == "no_contact":  # the pad never loads the tip
        rows = phase == "touch[2]"
        df.loc[rows, "force_n"] = 0.01
        df.loc[rows, "tendon_force_n"] = df.loc[rows, "tendon_force_n"].iloc[0]
    elif fault == "impossible":  # the encoder says 30 mm further than the tip can be
        df.loc[phase == "touch[3]", "stage_mm"] += 30.0
    elif fault == "loaded":  # something presses the tip before the pad moves
        df.loc[phase == "touch[1]", "force_n"] += 1.0
    else:  # the lead screw stops 5 mm into the approach and the pad never arrives
        rows = phase == "touch[4]"
        s = df.loc[rows, "stage_mm"].to_numpy()
        df.loc[rows, "stage_mm"] = np.minimum(s, s.min() + 5.0)
        df.loc[rows, "force_n"] = 0.01
    return df


def test_a_contact_the_geometry_does_not_allow_is_refused_and_the_earlier_version_stays(
    touched,
):
    root = touched["root"]
    out = processed_path(root / "processed", "bench-bad")
    df = touched["df"].assign(session="bench-bad")
    write_processed(df, out)
    first = calibrate.run(_cfg(touched, "bench-bad"))["targets"]["theta_pip_deg"]
    before = (Path(first["path"]) / "manifest.json").read_bytes()
    write_processed(_faulty(df, "impossible"), out)
    with pytest.raises(
        CalibrateError, match=r"bench-bad: touch\[3\]: contact at .* impossible for this finger"
    ):
        calibrate.run(_cfg(touched, "bench-bad", "overwrite=true"))
    assert (Path(first["path"]) / "manifest.json").read_bytes() == before


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ("no_contact", r"bench-t: touch\[2\]: no contact within the stage's travel"),
        ("loaded", r"bench-t: touch\[1\]: the tip is already loaded at the start"),
        ("stall", r"bench-t: touch\[4\]: the stage stalled at"),
    ],
)
def test_a_touch_that_cannot_be_read_is_refused_naming_session_and_posture(touched, fault, message):
    cfg = _cfg(touched, "bench-t")
    rows = touch_routine_rows(_faulty(touched["df"], fault), "bench-t")
    with pytest.raises(TouchError, match=message):
        touch_data(rows, touched["estimators"], cfg.rig.stage.touch, "bench-t")
