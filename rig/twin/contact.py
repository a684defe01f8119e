"""The linear stage, its contact surface, and the force it presses into the fingertip.

Stage position 0 is the surface barely touching the pad; the force is ``k(surface) c**exponent``
on the pad's compression, read by two load cells, optionally yielding the finger
(``torque_enabled``, :func:`solve_pressed_tip`). See docs/twin.md, "The stage and the press".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from rig.interfaces import SURFACES, StageState
from rig.twin.config import TwinContact
from rig.twin.finger import FingerState, FingerStatics, PadSpring

if TYPE_CHECKING:
    from rig.twin.world import World


def contact_force_n(depth_mm: float, surface: str, cfg: TwinContact) -> float:
    """Normal force of the surface pressed ``depth_mm`` into the pad (0 without contact)."""
    if not cfg.enabled or surface == "none" or depth_mm <= 0.0:
        return 0.0
    k = getattr(cfg.stiffness_n_per_mm, surface)
    return k * depth_mm**cfg.force_exponent


def force_components_n(force_n: float, cfg: TwinContact) -> tuple[float, float]:
    """``(F_x, F_z)`` on the fingertip in the finger's base frame."""
    a = math.radians(cfg.force_direction_deg)
    return force_n * math.cos(a), force_n * math.sin(a)


@dataclass
class PressedTip:
    """The finger and the pad solved together under one stage travel."""

    #: The finger's statics under the tip force.
    state: FingerState
    #: Pad force, N (the pad law at ``compression_mm``).
    force_n: float
    #: The pad's compression: stage travel beyond first contact minus ``deflection_mm``.
    compression_mm: float
    #: How far the tip yielded along the press direction from its unloaded pose, mm.
    deflection_mm: float


def tip_xz_mm(statics: FingerStatics, state: FingerState) -> tuple[float, float]:
    """Fingertip ``(x, z)`` in the base frame, mm."""
    p = statics.points_mm(state.theta_rad)[4]
    return float(p[0]), float(p[2])


def solve_pressed_tip(
    statics: FingerStatics,
    free: FingerState,
    flexor_mm: float,
    extensor_mm: float,
    gains: tuple[float, float],
    stage_mm: float,
    surface: str,
    cfg: TwinContact,
    warm: PressedTip | None = None,
) -> PressedTip:
    """The press with the finger yielding: pad law and finger statics consistent.

    The stage moves ``stage_mm`` beyond first contact with the unloaded finger ``free`` (the
    statics at the same tendon travels without a tip load). Under a force ``F`` along the press
    direction ``u`` the tip yields ``d = (p - p_free) . u``, the pad is compressed
    ``stage_mm - d`` and pushes back with the pad law; the finger's statics under that tip load
    and the pad law are solved together (:meth:`~rig.twin.finger.FingerStatics.solve_press`),
    warm-started at the previous step's pose.
    """
    travel = max(float(stage_mm), 0.0) if surface != "none" else 0.0
    if contact_force_n(travel, surface, cfg) <= 0.0:
        return PressedTip(free, 0.0, travel, 0.0)
    pad = PadSpring(
        stiffness=getattr(cfg.stiffness_n_per_mm, surface),
        exponent=cfg.force_exponent,
        travel_mm=travel,
        origin_xz_mm=tip_xz_mm(statics, free),
        direction_xz=force_components_n(1.0, cfg),
    )
    theta0 = (warm.state if warm is not None and warm.force_n > 0 else free).theta_rad
    state, force, compression = statics.solve_press(
        flexor_mm, extensor_mm, theta0, gains, pad, cfg.press_newton_iterations
    )
    return PressedTip(state, force, compression, travel - compression)


#: The stage's frames: ``press`` (position 0 barely touches the tip, ch. VI 3.1) and ``touch``
#: (position along the axis from ``stage.touch.origin_mm``, fixed to the rig; rig/touch.py).
STAGE_FRAMES = ("press", "touch")


class StageAxis:
    """Stage kinematics: constant speed towards the target, inside the travel."""

    def __init__(self, travel_mm: list[float], speed_mm_s: float) -> None:
        self.lo, self.hi = float(travel_mm[0]), float(travel_mm[1])
        self.press_travel = (self.lo, self.hi)
        self.position_mm = self.lo
        self.target_mm = self.lo
        self.speed = float(speed_mm_s)
        self.surface = "none"
        self.frame = "press"
        #: A stalled lead screw (tests, the touch routine's refusals): the stage stops here.
        self.stall_at_mm: float | None = None

    def step(self, dt_s: float) -> None:
        err = self.target_mm - self.position_mm
        reach = self.speed * dt_s
        if abs(err) <= reach:
            self.position_mm = self.target_mm
        else:
            self.position_mm += reach if err > 0 else -reach
        if self.stall_at_mm is not None:
            self.position_mm = min(self.position_mm, self.stall_at_mm)


class TwinStage:
    """:class:`rig.interfaces.ContactStage` of the twin (a third Dynamixel, as in ch. VI 3)."""

    def __init__(self, world: World) -> None:
        self._world = world

    def start(self) -> None:
        self._world.advance_to_now()

    def move_to(self, position_mm: float) -> None:
        """Set the target, clamped to ``stage.travel_mm``; the stage moves at its max speed."""
        w = self._world
        w.advance_to_now()
        w.stage.target_mm = min(max(float(position_mm), w.stage.lo), w.stage.hi)

    def set_frame(self, frame: str) -> None:
        """``press`` or ``touch`` (:data:`STAGE_FRAMES`): what the position measures. Entering
        the touch frame the stage starts at its touch travel's near end (homed there)."""
        if frame not in STAGE_FRAMES:
            raise ValueError(f"stage: {frame!r} is not a stage frame ({', '.join(STAGE_FRAMES)})")
        w = self._world
        w.advance_to_now()
        st = w.stage
        if frame == st.frame:
            return
        touch = w.cfg.stage.touch
        if frame == "touch" and touch is None:
            raise ValueError("stage: the rig has no touch axis (rig.stage.touch)")
        st.frame = frame
        st.lo, st.hi = (float(v) for v in touch.travel_mm) if frame == "touch" else st.press_travel
        st.position_mm = st.target_mm = st.lo

    def set_surface(self, surface: str) -> None:
        """Declare the surface on the stage (``soft``, ``hard`` or ``none``)."""
        if surface not in SURFACES:
            raise ValueError(
                f"stage: {surface!r} is not a surface the stage carries (one of "
                f"{', '.join(SURFACES)})"
            )
        self._world.advance_to_now()
        self._world.stage.surface = surface

    def read_state(self) -> StageState:
        """Position as the stage XL430's encoder reports it: whole ticks of the lead screw."""
        w = self._world
        w.advance_to_now()
        now = w.clock.now_ns()
        position_mm = w.stage.position_mm
        pitch = w.cfg.stage.lead_screw_pitch_mm
        if pitch is not None:
            ticks_per_mm = w.cfg.motor.ticks_per_rev / pitch
            position_mm = round(position_mm * ticks_per_mm) / ticks_per_mm
        return StageState(
            device_time_ms=w.stage_clock.read(now),
            host_time_ns=now,
            position_mm=position_mm,
            target_mm=w.stage.target_mm,
            surface=w.stage.surface,
        )

    def stop(self) -> None:
        """Nothing to release on the twin."""
