"""The tactile jobs' settings, typed: ``configs/tactile/tilt_fit.yaml`` and ``stickslip.yaml``.

Both files are composed into the config as ``tactile.tilt_fit`` and ``tactile.stickslip``,
so any key can be set on the command line (``make tactile-report
ARGS="tactile.stickslip.dt_s=0.002"``). A wrong type is refused by the compose (exit 2), a
value out of its bounds by :func:`pipeline.config.validate_config`, and a value outside the
pad's own ranges (``rig.tactile``) by :func:`check_against_pad`, each naming the key, before the
job records or simulates anything. :func:`read_settings` reads one file the same way without
Hydra (tests, benchmarks), naming the file.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from rig.config import RANGE, ConfigError, PhaseClassifierConfig, TactileConfig, from_dict, validate
from rig.twin.stickslip import StickSlipTest

POSITIVE = {"gt": 0.0, "finite": True}
NONNEG = {"ge": 0.0, "finite": True}


@dataclass
class TiltProtocol:
    """``configs/tactile/tilt_fit.yaml``: how the pad is tilted and read."""

    tilt_range_deg: list[float] = field(metadata=RANGE)
    sweep_period_s: float = field(metadata=POSITIVE)
    cycles: int = field(metadata={"ge": 1})
    normal_force_n: float = field(metadata=NONNEG)
    angle_error_deg: float = field(metadata=NONNEG)
    #: Every n-th board sample is a data point.
    sample_every: int = field(metadata={"ge": 1})

    def __validate__(self, path: str) -> None:
        lo, hi = self.tilt_range_deg
        if not 0.0 <= lo < hi:
            raise ConfigError(f"{path}.tilt_range_deg: need 0 <= lo < hi, got {[lo, hi]}")


@dataclass
class IndenterFriction:
    """One indenter surface against the silicone."""

    mu_static: float = field(metadata=POSITIVE)
    mu_coulomb: float = field(metadata=POSITIVE)

    def __validate__(self, path: str) -> None:
        if self.mu_coulomb > self.mu_static:
            raise ConfigError(
                f"{path}.mu_coulomb: {self.mu_coulomb:g} is above mu_static {self.mu_static:g} "
                "(need 0 < mu_coulomb <= mu_static)"
            )


@dataclass
class StickSlipSettings:
    """``configs/tactile/stickslip.yaml``: the loading-machine test and its case grid."""

    stage_speed_mm_s: float = field(metadata=POSITIVE)
    rest_s: float = field(metadata=NONNEG)
    duration_s: float = field(metadata=POSITIVE)
    dt_s: float = field(metadata=POSITIVE)
    contact_stiffness_n_per_mm: float = field(metadata=POSITIVE)
    contact_damping_n_s_per_mm: float = field(metadata=NONNEG)
    stribeck_velocity_mm_s: float = field(metadata=POSITIVE)
    pre_slip_share: float = field(metadata={"ge": 0.0, "le": 1.0})
    slip_share: float = field(metadata={"gt": 0.0, "finite": True})
    contact_length_mm: float = field(metadata=POSITIVE)
    release_tail_s: float = field(metadata=NONNEG)
    materials: list[str]
    normal_forces_n: list[float]
    indenters: dict[str, IndenterFriction]
    match_window_s: float = field(metadata=POSITIVE)
    label_tolerance_s: float = field(metadata=NONNEG)
    #: The classifier thresholds searched by the held-out fit: ``{rig.tactile.classifier key:
    #: values}``; keys not given keep the rig's value.
    threshold_grid: dict[str, list[float]] = field(default_factory=dict)

    def __validate__(self, path: str) -> None:
        names = PhaseClassifierConfig.__dataclass_fields__
        for key, values in self.threshold_grid.items():
            if key not in names:
                raise ConfigError(
                    f"{path}.threshold_grid.{key}: not a classifier threshold (one of "
                    f"{', '.join(names)})"
                )
            if not values:
                raise ConfigError(f"{path}.threshold_grid.{key}: at least one value is needed")
            at_most_1 = key in ("pre_slip_fraction", "slip_exit_fraction")
            for i, v in enumerate(values):
                if not (0.0 < v < float("inf")) or (at_most_1 and v > 1.0):
                    bound = "> 0 and <= 1" if at_most_1 else "> 0"
                    raise ConfigError(
                        f"{path}.threshold_grid.{key}[{i}]: {v:g} is out of bounds ({bound})"
                    )
        if self.dt_s >= self.duration_s:
            raise ConfigError(
                f"{path}.dt_s: the step {self.dt_s:g} s is not below duration_s "
                f"{self.duration_s:g} s"
            )
        if self.pre_slip_share >= self.slip_share:
            raise ConfigError(
                f"{path}.pre_slip_share: {self.pre_slip_share:g} is not below slip_share "
                f"{self.slip_share:g}"
            )
        for key in ("materials", "normal_forces_n", "indenters"):
            if not getattr(self, key):
                raise ConfigError(f"{path}.{key}: at least one is needed")

    def test(self) -> StickSlipTest:
        """The loading-machine test of one case."""
        names = StickSlipTest.__dataclass_fields__
        return StickSlipTest(**{k: float(getattr(self, k)) for k in names})

    def grid(self) -> dict[str, Any]:
        """The case grid and scoring windows (indenters as ``{name: {mu_static, mu_coulomb}}``)."""
        return {
            "materials": list(self.materials),
            "normal_forces_n": [float(f) for f in self.normal_forces_n],
            "indenters": {k: asdict(v) for k, v in self.indenters.items()},
            "match_window_s": float(self.match_window_s),
            "label_tolerance_s": float(self.label_tolerance_s),
            "threshold_grid": {k: [float(v) for v in vs] for k, vs in self.threshold_grid.items()},
        }


@dataclass
class TactileSettings:
    """``tactile:`` of the composed config."""

    tilt_fit: TiltProtocol
    stickslip: StickSlipSettings


def read_settings(cls: type, path: Path | str) -> Any:
    """``cls`` from one settings file without Hydra; errors name the file and the key."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: missing")
    try:
        doc = yaml.safe_load(path.read_text()) or {}
        return validate(from_dict(cls, doc, ""), "")
    except ConfigError as exc:
        raise ConfigError(f"{path}: {str(exc).lstrip('.')}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not readable YAML ({' '.join(str(exc).split())})") from None


def check_against_pad(settings: TactileSettings, tac: TactileConfig) -> None:
    """The settings inside the pad's own ranges (``rig.tactile``), or a :class:`ConfigError`."""
    path = "tactile.stickslip"
    for i, material in enumerate(settings.stickslip.materials):
        if material not in tac.materials:
            raise ConfigError(
                f"{path}.materials[{i}]: {material!r} is not one of the pad's materials "
                f"{sorted(tac.materials)} (rig.tactile.materials)"
            )
    lo, hi = tac.force_linear_n
    for i, force in enumerate(settings.stickslip.normal_forces_n):
        if not lo <= force <= hi:
            raise ConfigError(
                f"{path}.normal_forces_n[{i}]: {force:g} N is outside the pad's linear range "
                f"{lo:g}-{hi:g} N (rig.tactile.force_linear_n)"
            )
    cal = settings.tilt_fit
    if cal.normal_force_n > hi:
        raise ConfigError(
            f"tactile.tilt_fit.normal_force_n: {cal.normal_force_n:g} N is above the pad's "
            f"linear range {lo:g}-{hi:g} N (rig.tactile.force_linear_n)"
        )
    if cal.tilt_range_deg[1] > tac.max_valid_tilt_deg:
        raise ConfigError(
            f"tactile.tilt_fit.tilt_range_deg: {cal.tilt_range_deg[1]:g} deg is past the "
            f"largest valid tilt {tac.max_valid_tilt_deg:g} deg (rig.tactile.max_valid_tilt_deg)"
        )
