"""The tactile pad's tilt fit job: twin sweep -> the thesis's line -> a sealed artifact."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.config import ConfigError, compose
from pipeline.tactile.tilt_fit import (
    export_fit,
    fit_line,
    format_summary,
    load_protocol,
    needs_run,
    record_tilt_sweep,
    run,
)
from rig.config import TactileConfig
from rig.controllers.grasp.tactile import TactileTiltLine
from rig.controllers.grasp.tactile_fit import TactileFit, load_tactile_fit
from rig.estimator.manifest import ArtifactError
from rig.grasp_model import deformation_from_tilt_mm


@pytest.fixture(scope="module")
def fit0(tac: TactileConfig) -> TactileFit:
    """The rig-seed-0 sweep's fit, recorded once for the module."""
    return fit_line(*record_tilt_sweep(tac, load_protocol(), 0), tac)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_twin_sweep_reproduces_the_thesis_fit(tac: TactileConfig, seed: int) -> None:
    # ch. II 2.2: f(theta) = -0.03871 theta + 1.002, RMSE 0.007148, over 0-10 deg.
    tilt, ratio = record_tilt_sweep(tac, load_protocol(), seed)
    fit = fit_line(tilt, ratio, tac)
    assert fit.p1_per_deg == pytest.approx(-0.03871, rel=0.02)
    assert fit.p2 == pytest.approx(1.002, abs=0.01)
    assert 0.005 < fit.rmse < 0.009, fit
    assert fit.n_points == 300 and fit.material == "dragon_skin_10"


def test_exported_like_the_models_sealed_reused_and_refused_when_edited(
    tac: TactileConfig, fit0: TactileFit, tmp_path: Path
) -> None:
    protocol = load_protocol()
    fit = fit0
    first = export_fit(fit, tmp_path, 0, protocol)
    assert first["version"] == "v1" and not first["reused"]
    assert load_tactile_fit(tmp_path / "tactile_tilt") == fit
    # The same fit again: the newest version is reused, not duplicated.
    assert export_fit(fit, tmp_path, 0, protocol)["reused"]
    other = fit_line(*record_tilt_sweep(tac, protocol, 1), tac)
    assert export_fit(other, tmp_path, 1, protocol)["version"] == "v2"
    assert load_tactile_fit(tmp_path / "tactile_tilt" / "latest") == other
    # One changed byte in model.json: refused, naming the file.
    meta = tmp_path / "tactile_tilt" / "v1" / "model.json"
    meta.write_text(meta.read_text().replace('"p2": 0.', '"p2": 1.'))
    with pytest.raises(ArtifactError, match=r"model\.json"):
        load_tactile_fit(tmp_path / "tactile_tilt" / "v1")


def test_a_controller_reads_deformation_through_the_exported_fit(
    tac: TactileConfig, fit0: TactileFit, tmp_path: Path
) -> None:
    protocol = load_protocol()
    fit = fit0
    export_fit(fit, tmp_path, 0, protocol)
    cal = TactileTiltLine(tac, load_tactile_fit(tmp_path / "tactile_tilt"))
    assert (cal.p1_per_deg, cal.p2) == (fit.p1_per_deg, fit.p2)
    # Through the twin's static response at 6 deg, the fit gives the deformation back to
    # within the fit's own error (RMSE / slope ~ 0.2 deg ~ 0.03 mm on the 15 mm ridge).
    import math

    import numpy as np

    from rig.twin.tactile import TactileSensor

    z = float(deformation_from_tilt_mm(math.radians(6.0), tac.pad_height_mm))
    ratio = TactileSensor(tac, np.random.default_rng(0)).static_ratio(0.0, z)
    assert cal.reading(ratio, 0.0).deformation_mm == pytest.approx(z, abs=0.04)


def test_the_job_writes_the_artifact_and_a_bad_protocol_names_the_key(tmp_path: Path) -> None:
    cfg = compose([f"paths.models={tmp_path}"])
    assert needs_run(cfg)
    result = run(cfg)
    assert Path(result["path"]).name == "v1" and not needs_run(cfg)
    assert format_summary(result).endswith(f"\nwrote {result['path']}")
    assert format_summary(run(cfg)).endswith(f"\nreused {result['path']}")  # the same fit
    meta = json.loads((Path(result["path"]) / "model.json").read_text())
    assert meta["kind"] == "tactile_tilt_fit" and meta["fit"]["p1_per_deg"] < 0
    bad = tmp_path / "tilt_fit.yaml"
    bad.write_text("tilt_range_deg: [0, 10]\nsweep_period_s: 10\n")
    with pytest.raises(ConfigError, match=r"tilt_fit\.yaml: cycles: missing"):
        load_protocol(bad)
    bad.write_text(bad.read_text() + "tilt_rang: 3\n")
    with pytest.raises(ConfigError, match=r"tilt_rang: unknown key"):
        load_protocol(bad)


def test_dark_or_saturated_samples_are_left_out_and_none_left_is_a_clear_error(
    tac: TactileConfig,
) -> None:
    import dataclasses

    protocol = load_protocol()
    # A photodiode that saturates above 0.9 of I0: the least tilted points are clipped, so they
    # are dropped, and the fit covers only the tilts it could see.
    low_ceiling = dataclasses.replace(tac, saturation_ratio=0.9)
    tilt, ratio = record_tilt_sweep(low_ceiling, protocol, 0)
    assert ratio.max() < 0.9 and 0 < tilt.size < 300
    assert tilt.min() > 1.5
    # A dark photodiode (everything below the dark threshold): no point survives.
    dark = dataclasses.replace(tac, dark_ratio=1.2)
    tilt, ratio = record_tilt_sweep(dark, protocol, 0)
    with pytest.raises(ValueError, match="0 valid points"):
        fit_line(tilt, ratio, dark)


def test_make_models_lists_the_tilt_fit_and_refuses_a_damaged_one(
    fit0: TactileFit, tmp_path: Path
) -> None:
    from pipeline.models import format_list, list_models

    protocol = load_protocol()
    fit = fit0
    export_fit(fit, tmp_path, 0, protocol)
    text = format_list(list_models(tmp_path), tmp_path)
    assert f"v1    f(theta) = {fit.p1_per_deg:.5f} theta_deg" in text
    (tmp_path / "tactile_tilt" / "v1" / "card.md").write_text("edited\n")
    text = format_list(list_models(tmp_path), tmp_path)
    assert "v1    REFUSED:" in text and "card.md" in text
