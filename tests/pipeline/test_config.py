"""Real Hydra composition of configs/ with the typed schema."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import DictConfig, OmegaConf

from pipeline.config import CONFIG_DIR, ConfigError, compose, validate_config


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
        ("routine_lengths_s=[5,90]", r"routine_lengths_s\[1\]: must lie in 5-60 s"),
        ("routine_sessions=-1", r"routine_sessions: must be >= 0"),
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


def _hydra(overrides: list[str], config_dir: Path = CONFIG_DIR) -> DictConfig:
    """Hydra's own compose, every file read and merged anew."""
    with initialize_config_dir(str(Path(config_dir).resolve()), version_base="1.3"):
        return hydra_compose("config", overrides=overrides)


#: Group choices, value overrides before and after them, root keys, lists of dicts, a delete.
SAME_AS_HYDRA = [
    [],
    ["rig.seed=3", "paths.raw=/tmp/r", "session=t", "overwrite=true"],
    ["model=thesis", "split=random", "model.epochs=7", "run=k"],
    ["protocol.phases.0.duration_s=2", "protocol=sweep", "protocol.phases.0.duration_s=4"],
    ["protocol.phases=[{kind:rest,duration_s:1.5}]", "sessions=[a,b]", "rig=hardware"],
    ["model.per_target={}", "~controller", "rig.seed=4", "rig.seed=5"],
]


@pytest.mark.parametrize("overrides", SAME_AS_HYDRA)
def test_compose_gives_hydras_config(overrides: list[str]) -> None:
    want = OmegaConf.to_container(_hydra(overrides))
    for _ in range(2):  # the first merges the group files, the second starts from that merge
        cfg = compose(overrides)
        assert OmegaConf.to_container(cfg) == want and OmegaConf.is_struct(cfg)


@pytest.mark.parametrize(
    "overrides",
    [["nosuch=1"], ["rig.nosuch=1"], ["model=nosuch"], ["rig.seed=abc"],
     ["model.hidden_units=2,3"], ["rig.seed=3", "rig.camera.fx=abc"]],
)  # fmt: skip
def test_compose_fails_as_hydra_does(overrides: list[str]) -> None:
    with pytest.raises(Exception) as want:
        _hydra(overrides)
    compose(["rig.seed=3"])  # the defaults' merge is cached: the value overrides fail on it
    with pytest.raises(type(want.value)) as got:
        compose(overrides)
    assert str(got.value) == str(want.value)


def test_a_composed_config_is_the_callers_own() -> None:
    cfg = compose(["rig.seed=3"])
    cfg.rig.seed = 99
    cfg.model.features.append("photodiode_v")
    again = compose(["rig.seed=3"])
    assert again.rig.seed == 3 and "photodiode_v" not in again.model.features


def test_an_edited_config_file_is_merged_anew(tmp_path: Path) -> None:
    folder = shutil.copytree(CONFIG_DIR, tmp_path / "configs")
    assert compose(["protocol=sweep"], folder).protocol.phases[0].duration_s == 3.0
    sweep = folder / "protocol" / "sweep.yaml"
    sweep.write_text(sweep.read_text().replace("duration_s: 3.0", "duration_s: 12.5"))
    assert compose(["protocol=sweep"], folder).protocol.phases[0].duration_s == 12.5
    assert compose(["protocol=sweep"]).protocol.phases[0].duration_s == 3.0  # the repository's
