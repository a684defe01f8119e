"""The numpy-side config loader and its validation."""

from __future__ import annotations

import re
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


# A twin configuration physically inconsistent is refused at load, the key named.
@pytest.mark.parametrize(
    ("file", "old", "new", "message"),
    [
        (
            "rig/twin.yaml",
            "stiffness_n_per_mm: {soft: 0.68,",
            "stiffness_n_per_mm: {soft: -0.68,",
            r"rig\.twin\.contact\.stiffness_n_per_mm\.soft: must be > 0",
        ),
        (
            "rig/common.yaml",
            "young_modulus_mpa: [168.52, 109.90]",
            "young_modulus_mpa: [109.90, 168.52]",
            r"rig\.finger\.fibre\.young_modulus_mpa: E\(F\) rises",
        ),
        (
            "rig/common.yaml",
            "coupling: {dip: 0.30,",
            "coupling: {dip: 0.40,",
            r"rig\.finger\.coupling: shares .* sum to 1, got 0\.4/0\.33/0\.37",
        ),
    ],
)
def test_a_physically_inconsistent_twin_is_refused_with_its_key(
    config_copy: Path, file: str, old: str, new: str, message: str
) -> None:
    _edit(config_copy / file, old, new)
    with pytest.raises(ConfigError, match=message):
        load_rig_config("twin", config_copy)


# --------------------------------------------------------------------------------------------
# Every number describing the rig carries its source: the thesis or "assumed".

#: What counts as a source in a comment: a place in the thesis, "assumed" (with its reason), a
#: value tuned (calibrated) to the thesis's figures, or the vendor's documentation.
SOURCE = re.compile(
    r"\bch\. ?[IVX]+\b|\bFig(ure)?s?\.? ?\d|\bTable \d|\beqs?\. ?\d|abstract|appendix|assumed"
    r"|calibrated|tuned|datasheet|e-manual|manual\b",
    re.IGNORECASE,
)
_KEY = re.compile(r"^(\s*)([\w.]+):(.*)$")


def _code(line: str) -> str:
    return line.split("#", 1)[0].rstrip()


def _comment(line: str) -> str:
    return line.split("#", 1)[1] if "#" in line and not line.lstrip().startswith("#") else ""


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _is_comment(line: str) -> bool:
    return line.lstrip().startswith("#")


def _is_number(value: str) -> bool:
    value = value.strip()
    if not value or value in ("null", "true", "false"):
        return False
    return bool(re.match(r"^[-+]?(\d|\.\d)|^[\[{].*\d", value))


def source_of(lines: list[str], i: int) -> str | None:
    """The comment that sources line ``i``'s key, or None.

    Its inline comment; else the comment block right above the run of siblings it belongs to
    (a sibling with its own comment ends the run, the parent's source then covers it); else its
    parent's source. A top-level section takes only the block right above it, not the file's
    header.
    """
    own = _comment(lines[i])
    if SOURCE.search(own):
        return own
    ind = _indent(lines[i])
    j = i - 1
    if ind == 0:
        block = []
        while j >= 0 and _is_comment(lines[j]):
            block.append(lines[j])
            j -= 1
        text = " ".join(block)
        return text if block and j >= 0 and SOURCE.search(text) else None
    while j >= 0:
        line = lines[j]
        if not line.strip() or (_is_comment(line) and _indent(line) != ind):
            j -= 1
            continue
        if _is_comment(line):
            block = []
            while j >= 0 and _is_comment(lines[j]) and _indent(lines[j]) == ind:
                block.append(lines[j])
                j -= 1
            text = " ".join(block)
            return text if SOURCE.search(text) else None
        if _indent(line) < ind:
            return source_of(lines, j)
        if _indent(line) == ind and _comment(line):
            while j >= 0 and (
                not lines[j].strip() or _is_comment(lines[j]) or _indent(lines[j]) >= ind
            ):
                j -= 1
            return source_of(lines, j) if j >= 0 else None
        j -= 1
    return None


def unsourced(text: str) -> list[str]:
    """``line: text`` of every numeric key in a rig YAML whose comments give no source."""
    lines = text.splitlines()
    out = []
    for i, line in enumerate(lines):
        m = _KEY.match(_code(line))
        if m is None or _is_comment(line) or m.group(2) == "seed" or not _is_number(m.group(3)):
            continue
        if source_of(lines, i) is None:
            out.append(f"{i + 1}: {line.strip()}")
    return out


def test_every_rig_number_has_its_source() -> None:
    missing = {
        p.name: bad
        for p in sorted((CONFIG_DIR / "rig").glob("*.yaml"))
        if (bad := unsourced(p.read_text()))
    }
    assert not missing, missing


def test_an_unmarked_value_fails_the_source_check() -> None:
    text = (CONFIG_DIR / "rig/common.yaml").read_text()
    assert not unsourced(text)
    # A new key without a comment, in a section whose neighbours carry their own.
    broken = text.replace(
        "  rate_hz: 50.0                # motor-state",
        "  bus_hz: 9.0\n  rate_hz: 50.0                # motor-state",
        1,
    )
    assert unsourced(broken) == [
        next(
            f"{i + 1}: bus_hz: 9.0"
            for i, line in enumerate(broken.splitlines())
            if line == "  bus_hz: 9.0"
        )
    ]
    # A source that is not one (a project document) does not count.
    block = [
        line for line in text.splitlines() if line.startswith("  # Azure Kinect colour stream")
    ]
    assert len(block) == 1
    nxt = text.splitlines()[text.splitlines().index(block[0]) + 1]
    cited = text.replace(f"{block[0]}\n{nxt}", "  # Azure Kinect colour stream (docs/design.md)", 1)
    got = [line.split(": ", 1)[1] for line in unsourced(cited)]
    assert got == ["width: 1280", "height: 720", "fps: 30.0"]


def test_the_values_the_thesis_does_not_give_are_marked_assumed() -> None:
    # Camera mode, moving-average window, motor polling rate, task-space x range: the thesis
    # gives none of them (searched), so each is "assumed" where it is set (the stage's speed
    # is the XL430's, from its datasheet).
    checks = {
        "rig/common.yaml": ("width: 1280", "height: 720", "fps: 30.0", "moving_average_n: 4",
                            "  rate_hz: 50.0                # motor"),
        "controller/task_space.yaml": ("x_range_m: [0.020, 0.030]",),
    }  # fmt: skip
    for name, keys in checks.items():
        lines = (CONFIG_DIR / name).read_text().splitlines()
        for key in keys:
            i = next(n for n, line in enumerate(lines) if line.strip().startswith(key.strip()))
            assert "assumed" in (source_of(lines, i) or ""), (name, key)
