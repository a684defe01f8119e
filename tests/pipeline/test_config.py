"""Real Hydra composition of configs/ with the typed schema."""

from __future__ import annotations

import pytest
from hydra.errors import ConfigCompositionException

from pipeline.config import ConfigError, compose, validate_config


def test_defaults_compose_and_validate() -> None:
    cfg = validate_config(compose())
    assert cfg.rig.kind == "twin"
    assert cfg.protocol.phases[0].kind == "rest"
    # fibercal's model and both of the thesis's protocols by default; the thesis's recipe
    # stays selectable as model=thesis, its random split as split=random.
    assert cfg.model.name == "fibercal" and cfg.run == "fibercal-both"
    assert cfg.split.kind == "both" and cfg.split.train_fraction == pytest.approx(0.7)
    thesis = validate_config(compose(["model=thesis", "split=random"]))
    assert thesis.model.hidden_units == 15 and thesis.run == "thesis-random"
    assert thesis.model.features == ["flexor_mm", "extensor_mm", "intensity_ratio"]


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "rig.finger.link_lengths_mm.distal=-3",
            r"rig\.finger\.link_lengths_mm\.distal: must be > 0",
        ),
        ("rig.finger.hard_stops_deg.dip=[80,0]", r"rig\.finger\.hard_stops_deg\.dip: range min 80"),
        ("rig.kind=lab", r"rig\.kind: must be one of"),
        ("split.train_fraction=1.5", r"split\.train_fraction: must be <= 1"),
        ("markers.min_area_px=9000", r"markers\.min_area_px: 9000"),
        (
            "protocol.phases.0.kind=sweep",
            r"protocol\.phases\[0\]: every session starts with a rest",
        ),
        ("model.prior=kinematic", r"model\.prior: must be one of"),
        (
            "model.features=[flexor_mm,extensor_mm,direction]",
            r"model\.features: prior 'kinematics_stretch' of theta_total_deg needs input "
            r"'flexor_stretch_mm'",
        ),
        (
            "model.per_target.force_n.prior=geometry",
            r"model\.per_target\.force_n\.prior: 'geometry' is not one of",
        ),
    ],
)
def test_bad_values_fail_naming_the_key(override: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        validate_config(compose([override]))


def test_wrong_type_fails_at_compose() -> None:
    with pytest.raises(ConfigCompositionException, match=r"rig\.camera\.fx"):
        compose(["rig.camera.fx=abc"])


def test_unknown_key_fails_at_compose() -> None:
    with pytest.raises(ConfigCompositionException, match="wheelbase"):
        compose(["rig.finger.wheelbase=3"])


def test_other_groups_switch() -> None:
    cfg = validate_config(compose(["rig=hardware", "split=loso", "protocol=press"]))
    assert cfg.rig.hardware is not None
    assert cfg.split.kind == "loso"
    assert cfg.protocol.phases[1].kind == "press"


@pytest.mark.parametrize(("launcher", "target"), [("local", "joblib"), ("slurm", "submitit")])
def test_launchers_compose(launcher: str, target: str) -> None:
    cfg = compose([f"hydra/launcher={launcher}"], return_hydra_config=True)
    assert target in cfg.hydra.launcher._target_.lower()
