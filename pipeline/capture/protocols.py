"""Motion protocols as data: a protocol config becomes a timeline of setpoints.

A :class:`Timeline` holds piecewise-linear knots of the commanded total flexion and stage depth,
and the phase segments (rest, calibrate, sweep, random, press) they belong to. The capture loop
asks it for the setpoint at each tick, so pacing (real time on hardware, simulated time on the
twin) stays in the loop and the protocol stays a pure function of the config and a seed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipeline.config import PhaseConfig, ProtocolConfig
from rig.config import JOINTS, ConfigError, FingerConfig, StageConfig
from rig.estimator.session_calibration import ROUTINE_HOLD_S, ROUTINE_REST_S
from rig.interfaces import SURFACES
from rig.kinematics import joint_angles_from_total, joint_limits_deg
from rig.touch import contact_jacobian, contact_position_mm


@dataclass(frozen=True)
class Segment:
    """One phase of the timeline, ``[start_s, end_s)``."""

    index: int
    kind: str
    start_s: float
    end_s: float
    surface: str = "none"
    frequency_hz: float = 0.0


@dataclass(frozen=True)
class Setpoint:
    """What the rig should be doing at one instant."""

    total_deg: float
    depth_mm: float
    segment: Segment


@dataclass(frozen=True)
class Timeline:
    """Setpoint knots over the whole protocol.

    ``t_s``, ``total_deg`` and ``depth_mm`` have the same length; setpoints between knots are
    linear interpolations, so a step is a ramp over the phase's ``move_s``.
    """

    t_s: NDArray[np.float64]
    total_deg: NDArray[np.float64]
    depth_mm: NDArray[np.float64]
    segments: tuple[Segment, ...]

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    @functools.cached_property
    def _starts_s(self) -> NDArray[np.float64]:
        return np.array([s.start_s for s in self.segments])

    def segment_at(self, t_s: float) -> Segment:
        i = int(np.searchsorted(self._starts_s, t_s, side="right")) - 1
        return self.segments[max(0, min(i, len(self.segments) - 1))]

    def setpoint_at(self, t_s: float) -> Setpoint:
        """Interpolated setpoint at ``t_s`` seconds from the protocol's start."""
        return Setpoint(
            total_deg=float(np.interp(t_s, self.t_s, self.total_deg)),
            depth_mm=float(np.interp(t_s, self.t_s, self.depth_mm)),
            segment=self.segment_at(t_s),
        )


class _Builder:
    def __init__(self) -> None:
        self.t: list[float] = [0.0]
        self.total: list[float] = [0.0]
        self.depth: list[float] = [0.0]
        self.segments: list[Segment] = []

    @property
    def now(self) -> float:
        return self.t[-1]

    def hold(self, duration_s: float) -> None:
        if duration_s > 0:
            self.go(self.total[-1], self.depth[-1], duration_s)

    def go(self, total_deg: float, depth_mm: float, over_s: float) -> None:
        self.t.append(self.now + max(over_s, 1e-6))
        self.total.append(total_deg)
        self.depth.append(depth_mm)


def _sweep(b: _Builder, phase: PhaseConfig) -> None:
    lo, hi = phase.total_deg
    n = max(1, round((hi - lo) / phase.step_deg))
    up = np.linspace(lo, hi, n + 1)
    levels = np.concatenate([up, up[-2::-1]])
    for _ in range(phase.cycles):
        for level in levels:
            b.go(float(level), 0.0, phase.move_s)
            b.hold(phase.dwell_s)


CALIBRATE_REST_S = ROUTINE_REST_S
CALIBRATE_HOLD_S = ROUTINE_HOLD_S


def calibration_phases(total_s: float, total_deg: tuple[float, float]) -> list[PhaseConfig]:
    """The session-calibration routine as phases: rest, then one slow close and release.

    A slow ramp over the calibration range (not steps) covers every posture once in each
    direction, so both branches of the sheath friction are seen in the shortest time.
    """
    ramp_s = max((total_s - CALIBRATE_REST_S - 2 * CALIBRATE_HOLD_S) / 2, 0.5)
    return [
        # The rest phase's move to the straight pose counts into its length.
        PhaseConfig(kind="rest", duration_s=CALIBRATE_REST_S - 0.5, move_s=0.5),
        PhaseConfig(
            kind="calibrate", total_deg=list(total_deg), move_s=ramp_s, dwell_s=CALIBRATE_HOLD_S
        ),
    ]


def _calibrate(b: _Builder, phase: PhaseConfig) -> None:
    lo, hi = phase.total_deg
    b.go(float(hi), 0.0, phase.move_s)
    b.hold(phase.dwell_s)
    b.go(float(lo), 0.0, phase.move_s)
    b.hold(phase.dwell_s)


def _random(
    b: _Builder, phase: PhaseConfig, finger: FingerConfig, rng: np.random.Generator
) -> None:
    lim = joint_limits_deg(finger)
    lo, hi = max(phase.total_deg[0], lim[:, 0].sum()), min(phase.total_deg[1], lim[:, 1].sum())
    for total in rng.uniform(lo, hi, size=phase.n_postures):
        b.go(float(total), 0.0, phase.move_s)
        b.hold(phase.dwell_s)


def total_for_mcp_deg(mcp_deg: float, finger: FingerConfig) -> float:
    """Total flexion at which the coupling puts the MCP joint at ``mcp_deg``."""
    w = np.asarray(finger.coupling.as_tuple(), dtype=np.float64)
    return float(mcp_deg * w.sum() / w[JOINTS.index("mcp")])


def _press(b: _Builder, phase: PhaseConfig, finger: FingerConfig) -> list[Segment]:
    segments: list[Segment] = []
    lo, hi = phase.depth_mm
    for mcp in phase.mcp_deg:
        start = b.now
        b.go(total_for_mcp_deg(mcp, finger), lo, phase.move_s)
        b.hold(phase.dwell_s)
        segments.append(Segment(-1, "press", start, b.now))  # moving, nothing in contact
        for surface in phase.surfaces:
            for f in phase.frequencies_hz:
                start = b.now
                # Triangle wave: load over half a period, unload over the other half.
                for _ in range(phase.cycles):
                    b.go(b.total[-1], hi, 0.5 / f)
                    b.go(b.total[-1], lo, 0.5 / f)
                b.hold(phase.dwell_s)
                segments.append(Segment(-1, "press", start, b.now, surface, f))
    return segments


#: A touch: the finger settles at its posture for this long before the pad approaches, s.
TOUCH_SETTLE_S = 0.3
#: How far past the nominal contact the slow approach reaches before it gives up: this much,
#: plus the contact's sensitivity to the joints (sum of |ds*/dtheta_j|, mm/deg) times a
#: mounting's joint error (assumed 4 deg, the order of the uncalibrated error), mm and deg.
TOUCH_REACH_MM = 3.0
TOUCH_REACH_DEG = 4.0
#: How far the pad backs off after a touch, mm.
TOUCH_BACKOFF_MM = 1.0
#: How far short of the approach's start the pad waits while the finger moves to the posture:
#: a session's finger may pass nearer the pad than the nominal one, mm.
TOUCH_CLEARANCE_MM = 4.0


@dataclass(frozen=True)
class TouchPlan:
    """One touch of the routine: the posture and the stage positions of its approach."""

    total_deg: float
    #: Where the pad would touch the nominal finger (no session error, no mounting offset), mm.
    nominal_mm: float
    #: The slow approach runs from ``start_mm`` to ``end_mm``; the pad backs off to ``retract_mm``.
    start_mm: float
    end_mm: float
    retract_mm: float


def touch_plans(
    totals_deg: list[float], finger: FingerConfig, stage: StageConfig
) -> list[TouchPlan]:
    """The routine's touches: each posture's nominal contact (rig.touch) and its approach, in
    the touch frame, inside the stage's touch travel."""
    t = stage.touch
    if t is None:
        raise ConfigError("rig.stage.touch: this rig has no touch axis (protocol.touch=true)")
    lo, hi = (float(v) for v in t.travel_mm)
    out = []
    for total in totals_deg:
        joints = joint_angles_from_total(total, finger)
        nominal = float(contact_position_mm(joints, finger, t))
        # At rest every joint is on its stop: only the mounting moves the tip.
        spread = (
            0.0 if total <= 0.0 else float(np.abs(contact_jacobian(joints, finger, t)[:3]).sum())
        )
        start = min(max(nominal - t.approach_margin_mm, lo), hi)
        end = min(nominal + TOUCH_REACH_MM + TOUCH_REACH_DEG * spread, hi)
        out.append(TouchPlan(float(total), nominal, start, end, max(start - TOUCH_BACKOFF_MM, lo)))
    return out


def touch_phases(totals_deg: list[float]) -> list[PhaseConfig]:
    """The touch routine as phases: the rest, then one touch per posture."""
    return [PhaseConfig(kind="rest", duration_s=CALIBRATE_REST_S - 0.5, move_s=0.5)] + [
        PhaseConfig(kind="touch", total_deg=[float(t), float(t)], move_s=0.8) for t in totals_deg
    ]


def _touch(b: _Builder, phase: PhaseConfig, plan: TouchPlan, stage: StageConfig) -> None:
    """Back the pad off, flex to the posture, settle, run fast to the approach's start, slowly
    on to its end (the capture loop retracts at contact), then back off."""
    assert stage.touch is not None
    fast = stage.max_speed_mm_s
    first = max(
        min(b.depth[-1], plan.start_mm - TOUCH_CLEARANCE_MM), float(stage.touch.travel_mm[0])
    )
    b.go(b.total[-1], first, abs(b.depth[-1] - first) / fast + 0.05)
    b.go(plan.total_deg, first, phase.move_s)
    b.hold(TOUCH_SETTLE_S)
    b.go(plan.total_deg, plan.start_mm, abs(plan.start_mm - first) / fast + 0.05)
    b.go(
        plan.total_deg, plan.end_mm, (plan.end_mm - plan.start_mm) / stage.touch.approach_speed_mm_s
    )
    b.go(plan.total_deg, plan.retract_mm, (plan.end_mm - plan.retract_mm) / fast + 0.05)


def check_press_surfaces(protocol: ProtocolConfig) -> None:
    """Every press phase's surfaces one the stage carries, or a :class:`ConfigError` naming the
    key: found before a device starts or a recording opens, not at the press itself."""
    for i, phase in enumerate(protocol.phases):
        if phase.kind != "press":
            continue
        if not phase.surfaces:
            raise ConfigError(f"protocol.phases[{i}].surfaces: a press phase needs a surface")
        for j, surface in enumerate(phase.surfaces):
            if surface not in SURFACES:
                raise ConfigError(
                    f"protocol.phases[{i}].surfaces[{j}]: {surface!r} is not a stage surface "
                    f"(one of {', '.join(SURFACES)})"
                )


def build_timeline(
    protocol: ProtocolConfig, finger: FingerConfig, seed: int, stage: StageConfig | None = None
) -> Timeline:
    """Turn a protocol config into setpoint knots and phase segments.

    Parameters
    ----------
    protocol
        The validated protocol (``configs/protocol/*.yaml``).
    finger
        Finger config: joint ranges bound the random postures, the coupling maps press postures
        given as MCP angles to total flexion.
    seed
        Seeds the random postures; the same seed gives the same timeline.
    stage
        The stage (``protocol.touch``: its touch axis plans the touches).
    """
    check_press_surfaces(protocol)
    rng = np.random.default_rng(seed)
    b = _Builder()
    segments: list[Segment] = []
    phases = list(protocol.phases)
    plans: list[TouchPlan] = []
    if protocol.calibrate and protocol.touch:
        if stage is None:
            raise ConfigError("protocol.touch: the touch routine needs the rig's stage")
        plans = touch_plans(protocol.touch_total_deg, finger, stage)
        phases = touch_phases(protocol.touch_total_deg) + phases
    elif protocol.calibrate:
        lo, hi = finger.total_angle_deg
        phases = calibration_phases(protocol.calibrate_s, (lo, hi)) + phases
    n_touch = 0
    for i, phase in enumerate(phases):
        start = b.now
        if phase.kind == "rest":
            b.go(0.0, 0.0, phase.move_s)
            b.hold(phase.duration_s)
        elif phase.kind == "sweep":
            _sweep(b, phase)
        elif phase.kind == "random":
            _random(b, phase, finger, rng)
        elif phase.kind == "calibrate":
            _calibrate(b, phase)
        elif phase.kind == "touch":
            if not plans:
                raise ConfigError(
                    f"protocol.phases[{i}]: a touch is part of the touch routine "
                    "(protocol.calibrate=true protocol.touch=true)"
                )
            assert stage is not None
            _touch(b, phase, plans[n_touch], stage)
            n_touch += 1
            # The pad's hard face (rig.twin.contact: the touch frame's surface).
            segments.append(Segment(i, "touch", start, b.now, "hard"))
            continue
        elif phase.kind == "press":
            for s in _press(b, phase, finger):
                segments.append(Segment(i, s.kind, s.start_s, s.end_s, s.surface, s.frequency_hz))
            continue
        segments.append(Segment(i, phase.kind, start, b.now))
    return Timeline(
        t_s=np.asarray(b.t),
        total_deg=np.asarray(b.total),
        depth_mm=np.asarray(b.depth),
        segments=tuple(segments),
    )
