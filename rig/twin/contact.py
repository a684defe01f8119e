"""The linear stage, its contact surface, and the force it presses into the fingertip.

Stage position 0 is the surface barely touching the fingertip pad (ch. VI 3.1: "starting from
barely contacting"); the penetration is the stage position, the finger's yielding under the load
neglected (the thesis observes the press does not change the finger's motion). The force is
``k(surface) * depth ** exponent`` along ``twin.contact.force_direction_deg`` in the finger's x-z
plane; the two load cells read its x and z components.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from rig.interfaces import StageState
from rig.twin.config import TwinContact

if TYPE_CHECKING:
    from rig.twin.world import World

SURFACES = ("soft", "hard", "none")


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


class StageAxis:
    """Stage kinematics: constant speed towards the target, inside the travel."""

    def __init__(self, travel_mm: list[float], speed_mm_s: float) -> None:
        self.lo, self.hi = float(travel_mm[0]), float(travel_mm[1])
        self.position_mm = self.lo
        self.target_mm = self.lo
        self.speed = float(speed_mm_s)
        self.surface = "none"

    def step(self, dt_s: float) -> None:
        err = self.target_mm - self.position_mm
        reach = self.speed * dt_s
        if abs(err) <= reach:
            self.position_mm = self.target_mm
        else:
            self.position_mm += reach if err > 0 else -reach


class TwinStage:
    """:class:`rig.interfaces.Stage` of the twin (driven by a third Dynamixel, as in ch. VI 3)."""

    def __init__(self, world: World) -> None:
        self._world = world

    def start(self) -> None:
        self._world.advance_to_now()

    def move_to(self, position_mm: float) -> None:
        """Set the target, clamped to ``stage.travel_mm``; the stage moves at its max speed."""
        w = self._world
        w.advance_to_now()
        w.stage.target_mm = min(max(float(position_mm), w.stage.lo), w.stage.hi)

    def set_surface(self, surface: str) -> None:
        """Declare the surface on the stage (``soft``, ``hard`` or ``none``)."""
        if surface not in SURFACES:
            raise ValueError(f"stage: surface must be one of {list(SURFACES)}, got {surface!r}")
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
