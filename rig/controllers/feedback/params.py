"""The typed ``params:`` of the estimator-fed controllers (posture, contact force), checked
against the rig before a device starts.

Numpy-free. :func:`parse_posture` and :func:`parse_contact` build the dataclasses from
``configs/controller/<name>.yaml`` and check every key's type, bounds and the rig's own ranges,
naming the key as the control stage composes it. The keys: docs/controllers.md, "Estimator-fed
loops".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rig.config import ConfigError, RigConfig, from_dict, validate
from rig.estimator.session_calibration import ROUTINE_HOLD_S, ROUTINE_REST_S
from rig.interfaces import SURFACES

PATH = "controller.params"
#: The shortest calibration routine: its rest, two holds and two ramps of at least 0.5 s
#: (:meth:`rig.controllers.feedback.loop.EstimatorLoop.calibrate`).
MIN_ROUTINE_S = ROUTINE_REST_S + 2 * ROUTINE_HOLD_S + 2 * 0.5
#: Surfaces the contact-force controllers press (``none`` presses nothing).
PRESS_SURFACES = tuple(s for s in SURFACES if s != "none")
#: Field metadata of a time or rate: a finite number above 0 (or at 0 with ``ge``).
POSITIVE = {"gt": 0.0, "finite": True}
NONNEG = {"ge": 0.0, "finite": True}
FINITE = {"finite": True}


@dataclass(kw_only=True)
class LoopSettings:
    """What every estimator-fed loop shares."""

    #: Control rate, Hz: between one tick per watchdog timeout and the board's sample rate.
    rate_hz: float = field(default=50.0, metadata=POSITIVE)
    #: Rest pose held before control starts (I0 and the front end's zero), s.
    rest_s: float = field(default=1.0, metadata=POSITIVE)
    settle_s: float = field(default=2.0, metadata=NONNEG)


@dataclass(kw_only=True)
class PostureParams(LoopSettings):
    """``params:`` of ``configs/controller/posture.yaml``."""

    #: Artifact path of the total-angle estimator.
    model: str
    #: The staircase of total flexion, deg, each held ``hold_s``.
    setpoints_deg: list[float]
    hold_s: float = field(metadata=POSITIVE)
    kp: float = field(default=0.0, metadata=NONNEG)
    ki: float = field(default=1.0, metadata=NONNEG)
    #: The camera-free calibration routine's length, s; 0: none.
    calibrate_s: float = field(default=0.0, metadata=NONNEG)
    #: A deliberate feed-forward error, deg.
    feedforward_bias_deg: float = field(default=0.0, metadata=FINITE)


@dataclass(kw_only=True)
class ContactParams(LoopSettings):
    """``params:`` of ``configs/controller/attenuation.yaml`` and ``force.yaml``."""

    mode: str = field(default="attenuation", metadata={"choices": ("attenuation", "force")})
    #: Attenuation mode: fractions of the pre-contact light; force mode: tip forces, N.
    targets: list[float]
    hold_s: float = field(default=8.0, metadata=POSITIVE)
    #: Posture held while pressed, total flexion in deg.
    posture_total_deg: float = field(default=30.0, metadata=FINITE)
    surface: str = field(default="hard", metadata={"choices": PRESS_SURFACES})
    #: Stage speed per unit of error (mm/s per unit attenuation, or per N); ``None``: the
    #: mode's default.
    kp: float | None = field(default=None, metadata=NONNEG)
    #: Force mode: artifact path of the force estimator, and whether its estimate before
    #: contact is taken as zero force.
    model: str | None = None
    tare: bool = True

    @property
    def kp_gain(self) -> float:
        """``kp``, or the mode's default (20 mm/s per unit attenuation, 0.8 mm/s per N)."""
        if self.kp is not None:
            return self.kp
        return 20.0 if self.mode == "attenuation" else 0.8


def _typed(cls: type, params: dict[str, Any]) -> Any:
    return validate(from_dict(cls, dict(params or {}), PATH), PATH)


def _check_loop(p: LoopSettings, rig_cfg: RigConfig, stale_after_s: float) -> None:
    # A tick longer than the watchdog's timeout could not tell a stale input from a slow loop;
    # one faster than the board's samples would run on repeated photodiode readings.
    lo, hi = 1.0 / stale_after_s, float(rig_cfg.board.rate_hz)
    if not lo <= p.rate_hz <= hi:
        raise ConfigError(
            f"{PATH}.rate_hz: must lie in {lo:g}-{hi:g} Hz (one tick per {stale_after_s:g} s "
            f"watchdog timeout to the board's rig.board.rate_hz), got {p.rate_hz:g}"
        )
    if p.rest_s * p.rate_hz < 2:
        raise ConfigError(
            f"{PATH}.rest_s: the rest must span at least 2 control ticks "
            f"({2 / p.rate_hz:g} s at {p.rate_hz:g} Hz), got {p.rest_s:g}"
        )


def _check_total(key: str, value: float, rig_cfg: RigConfig) -> None:
    lo, hi = rig_cfg.finger.total_angle_deg
    if not lo <= value <= hi:
        raise ConfigError(
            f"{PATH}.{key}: {value:g} deg is outside the finger's total flexion "
            f"{lo:g}-{hi:g} deg (rig.finger.total_angle_deg)"
        )


def parse_posture(
    params: dict[str, Any], rig_cfg: RigConfig, stale_after_s: float = 0.2
) -> PostureParams:
    """Typed and checked posture params; a :class:`ConfigError` names the key."""
    p: PostureParams = _typed(PostureParams, params)
    _check_loop(p, rig_cfg, stale_after_s)
    if not p.setpoints_deg:
        raise ConfigError(f"{PATH}.setpoints_deg: at least one setpoint is needed")
    for i, value in enumerate(p.setpoints_deg):
        _check_total(f"setpoints_deg[{i}]", value, rig_cfg)
    if p.settle_s >= p.hold_s:
        raise ConfigError(
            f"{PATH}.settle_s: {p.settle_s:g} s is not below hold_s {p.hold_s:g} s (no part of a "
            "step would be scored)"
        )
    if 0.0 < p.calibrate_s < MIN_ROUTINE_S:
        raise ConfigError(
            f"{PATH}.calibrate_s: 0 (no routine) or at least {MIN_ROUTINE_S:g} s (its rest, "
            f"holds and ramps), got {p.calibrate_s:g}"
        )
    return p


def parse_contact(
    params: dict[str, Any], rig_cfg: RigConfig, stale_after_s: float = 0.2
) -> ContactParams:
    """Typed and checked contact-force params; a :class:`ConfigError` names the key."""
    p: ContactParams = _typed(ContactParams, params)
    _check_loop(p, rig_cfg, stale_after_s)
    _check_total("posture_total_deg", p.posture_total_deg, rig_cfg)
    if p.settle_s * p.rate_hz < 2:
        raise ConfigError(
            f"{PATH}.settle_s: the pre-contact reference needs at least 2 control ticks "
            f"({2 / p.rate_hz:g} s at {p.rate_hz:g} Hz), got {p.settle_s:g}"
        )
    if not p.targets:
        raise ConfigError(f"{PATH}.targets: at least one target is needed")
    if p.mode == "force":
        if not p.model:
            raise ConfigError(f"{PATH}.model: missing (mode force needs the force estimator)")
        force_range = rig_cfg.finger.tip_force_n
        if force_range is None:
            raise ConfigError("rig.finger.tip_force_n: missing (the force targets' range)")
        hi = float(force_range[1])
        for i, target in enumerate(p.targets):
            if not 0.0 < target <= hi:
                raise ConfigError(
                    f"{PATH}.targets[{i}]: {target:g} N is outside the tip's force range "
                    f"0 < F <= {hi:g} N (rig.finger.tip_force_n)"
                )
    for i, target in enumerate(p.targets if p.mode == "attenuation" else ()):
        if not 0.0 < target < 1.0:
            raise ConfigError(
                f"{PATH}.targets[{i}]: {target:g} is not a share of the pre-contact light lost "
                "(0 < target < 1)"
            )
    return p
