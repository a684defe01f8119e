"""The typed ``params:`` of ``configs/controller/grasp_*.yaml`` (for :mod:`.anti_slip`).

Numpy-free. :func:`parse_params` builds :class:`GraspParams` from the yaml mapping and checks
every bound, naming the key as the control stage composes it
(``controller.params.reference.a_m: must be < 0, got 1.0``). No scenario number has a default here:
they live in the yaml files. See docs/controllers.md, "Anti-slip grasping and the tactile pad".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from rig.config import RANGE, ConfigError, from_dict, validate
from rig.controllers.grasp.mrac import MRACGains
from rig.grasp_model import BottleScenario

CONTROLLERS = ("mrac", "slip", "none")
SCENARIOS = ("table3", "bottle")


@dataclass
class ReferenceSettings:
    """``params.reference``: the reference model of eq. 7 (the MRAC's, and what every
    controller's tracking is scored against)."""

    a_m: float = field(metadata={"finite": True})
    b_m: float = field(metadata={"finite": True})


@dataclass
class MRACSettings:
    """``params.mrac``: rates and initial gains (units of the scenario)."""

    gamma: list[float]
    k_x0: float = field(default=0.0, metadata={"finite": True})
    k_i0: float = field(default=0.0, metadata={"finite": True})
    #: Initial Theta_hat; ``None``: the scenario's initial command (bottle: the initial distance).
    theta0: float | None = field(default=None, metadata={"finite": True})
    b_sign: int = field(default=1, metadata={"choices": (-1, 1)})
    dead_zone: float = field(default=0.0, metadata={"ge": 0.0, "finite": True})


@dataclass
class SlipSettings:
    """``params.slip``: the compensation baseline."""

    #: Jaws closed per unit of new slip deformation (bottle: 1.0 closes them by the slip the
    #: pad saw, u -= gain * dz in mm; table3: u -= gain * dx in m).
    gain: float = field(metadata={"ge": 0.0, "finite": True})
    #: Deformation growth below this is noise, not slip (mm on the bottle, m on table3).
    deadband: float = field(metadata={"ge": 0.0, "finite": True})
    #: Bottle: compensate only while the phase classifier reports pre-slip or slip (the
    #: thesis's "keep the signal uniform once it begins its slow decrease").
    gate_on_phase: bool = False


@dataclass
class Table3Scenario:
    """``params.table3``: the thesis's Table 3 simulation (SI units; the plant's sigma0, sigma3,
    k and mu are rig numbers, ``rig.gripper.table3``)."""

    #: F_n = k y + alpha (eq. 3); the thesis does not give alpha.
    alpha_n: float = field(metadata={"finite": True})
    x0_m: float = field(metadata={"finite": True})
    #: Input clamp (grip displacement), m.
    u_limits_m: list[float] = field(metadata=RANGE)
    #: |slip rate| below this counts as "reached zero", mm/s.
    slip_rate_tol_mm_s: float = field(metadata={"gt": 0.0, "finite": True})


@dataclass
class WatchdogSettings:
    """``params.watchdog``: when the tactile stream counts as stale or invalid."""

    timeout_s: float = field(metadata={"gt": 0.0, "finite": True})
    max_invalid: int = field(metadata={"ge": 0})


@dataclass
class FaultSettings:
    """``params.fault``: inject a sensor or gripper fault (tests, demonstrations)."""

    kind: str = field(
        default="none",
        metadata={"choices": ("none", "stale", "invalid", "dark", "saturated", "gripper_silent")},
    )
    at_s: float = field(default=math.inf, metadata={"ge": 0.0})


@dataclass
class GraspParams:
    """The ``params:`` mapping of ``configs/controller/grasp_*.yaml``, typed.

    The block of the chosen scenario (``table3`` / ``bottle``) and of the chosen controller
    (``mrac`` / ``slip``) must be given; no scenario number has a default in code.
    """

    controller: str = field(metadata={"choices": CONTROLLERS})
    scenario: str = field(metadata={"choices": SCENARIOS})
    duration_s: float = field(metadata={"gt": 0.0, "finite": True})
    #: Physics step, s.
    dt_s: float = field(metadata={"gt": 0.0, "finite": True})
    watchdog: WatchdogSettings
    reference: ReferenceSettings
    #: Controller rate; ``None``: every physics step on table3, ``rig.gripper.control_hz`` on
    #: the bottle.
    control_hz: float | None = field(default=None, metadata={"gt": 0.0, "finite": True})
    mrac: MRACSettings | None = None
    slip: SlipSettings | None = None
    table3: Table3Scenario | None = None
    bottle: BottleScenario | None = None
    fault: FaultSettings = field(default_factory=FaultSettings)
    #: Jaws closed when the phase classifier (rig.tactile.classifier) reports a slip, mm (the
    #: slip and MRAC controllers on the bottle; 0 ignores it). A slip relaxes the pad, so the
    #: deformation alone would read it as less slip, not more.
    slip_alarm_close_mm: float = field(default=0.0, metadata={"ge": 0.0, "finite": True})
    #: Slope window of the phase classifier on the bottle, s (``None``: rig.tactile.classifier's;
    #: a grasp creeps far slower than the loading machine moves).
    classifier_window_s: float | None = field(default=None, metadata={"gt": 0.0, "finite": True})

    def __validate__(self, path: str) -> None:
        for block in (self.controller, self.scenario):
            if block in ("mrac", "slip", "table3", "bottle") and getattr(self, block) is None:
                raise ConfigError(f"{path}.{block}: missing ({block!r} is selected)")
        if self.dt_s > self.duration_s:
            raise ConfigError(
                f"{path}.dt_s: the physics step {self.dt_s:g} s is longer than duration_s "
                f"{self.duration_s:g} s"
            )
        if self.control_hz is not None and self.control_hz * self.dt_s > 1.0:
            raise ConfigError(
                f"{path}.control_hz: {self.control_hz:g} Hz is faster than the physics step "
                f"dt_s {self.dt_s:g} s"
            )
        if not self.reference.a_m < 0:
            raise ConfigError(f"{path}.reference.a_m: must be < 0, got {self.reference.a_m}")
        if self.mrac is not None:
            if len(self.mrac.gamma) != 3:
                raise ConfigError(f"{path}.mrac.gamma: three rates expected, got {self.mrac.gamma}")
            if not all(math.isfinite(g) and g > 0 for g in self.mrac.gamma):
                raise ConfigError(
                    f"{path}.mrac.gamma: rates must be finite and > 0, got {self.mrac.gamma}"
                )


def parse_params(params: dict[str, Any]) -> GraspParams:
    """Type and check ``params``; errors name the key (``controller.params.reference.a_m: ...``)."""
    typed = from_dict(GraspParams, dict(params), "controller.params")
    return validate(typed, "controller.params")


def mrac_gains(s: MRACSettings, ref: ReferenceSettings, theta0: float) -> MRACGains:
    """The MRAC's gains from ``params.mrac`` and ``params.reference``."""
    g = s.gamma
    return MRACGains(
        a_m=ref.a_m,
        b_m=ref.b_m,
        gamma=(float(g[0]), float(g[1]), float(g[2])),
        k_x0=s.k_x0,
        k_i0=s.k_i0,
        theta0=theta0 if s.theta0 is None else s.theta0,
        b_sign=s.b_sign,
        dead_zone=s.dead_zone,
    )
