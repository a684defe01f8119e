"""The numpy-side config loader and its validation."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from rig.config import CONFIG_DIR, ConfigError, load_rig_config


@pytest.fixture
def config_copy(tmp_path: Path) -> Path:
    shutil.copytree(CONFIG_DIR, tmp_path / "configs")
    return tmp_path / "configs"


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"fixture out of date: {old!r} not in {path}"
    path.write_text(text.replace(old, new, 1))


def test_every_rig_config_loads() -> None:
    twin = load_rig_config("twin")
    hw = load_rig_config("hardware")
    assert twin.kind == "twin" and hw.kind == "hardware"
    assert hw.hardware is not None and hw.hardware.motor_baudrate > 0
    # The finger geometry is shared, read from one file.
    assert twin.finger == hw.finger


def test_negative_length_names_the_key(config_copy: Path) -> None:
    _edit(config_copy / "rig/common.yaml", "a_mm: {dip: 5.80", "a_mm: {dip: -5.80")
    with pytest.raises(ConfigError, match=r"rig\.finger\.tendon\.a_mm\.dip: must be > 0"):
        load_rig_config("twin", config_copy)


def test_inverted_range_names_the_key(config_copy: Path) -> None:
    _edit(
        config_copy / "rig/common.yaml",
        "pip: [0.0, 65.0], mcp: [0.0, 80.0]",
        "pip: [65.0, 0.0], mcp: [0.0, 80.0]",
    )
    with pytest.raises(ConfigError, match=r"rig\.finger\.operating_deg\.pip: range min 65"):
        load_rig_config("twin", config_copy)


def test_unknown_joint_names_the_key(config_copy: Path) -> None:
    _edit(config_copy / "rig/common.yaml", "r_mm: {dip: 3.40,", "r_mm: {ring: 1.0, dip: 3.40,")
    with pytest.raises(ConfigError, match=r"rig\.finger\.tendon\.r_mm\.ring: unknown key"):
        load_rig_config("twin", config_copy)


def test_missing_key_is_named(config_copy: Path) -> None:
    _edit(config_copy / "rig/common.yaml", "  pulley_radius_mm: 8.0", "")
    with pytest.raises(ConfigError, match=r"rig\.motor\.pulley_radius_mm: missing"):
        load_rig_config("twin", config_copy)


def test_operating_range_must_sit_inside_hard_stops(config_copy: Path) -> None:
    _edit(config_copy / "rig/common.yaml", "mcp: [0.0, 80.0]}", "mcp: [0.0, 95.0]}")
    with pytest.raises(ConfigError, match=r"operating_deg\.mcp.*hard stops"):
        load_rig_config("twin", config_copy)


def test_unknown_rig_is_refused() -> None:
    with pytest.raises(ConfigError, match="rig=nope"):
        load_rig_config("nope")
