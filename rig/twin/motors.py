"""The two XL430 tendon motors of the twin, in position mode with a profile velocity.

Goals and states in tendon ticks from the rest pose read at start, as every
:class:`rig.interfaces.MotorBus`. See docs/twin.md, "The motors and their present load".
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rig.interfaces import MotorCommand, MotorState
from rig.kinematics import mm_from_ticks, ticks_from_mm

if TYPE_CHECKING:
    from rig.twin.world import World


class MotorAxis:
    """One motor: moves towards its goal at the profile velocity; holds whole ticks."""

    def __init__(self, rest_ticks: int, speed_ticks_per_s: float) -> None:
        self.rest_ticks = int(rest_ticks)
        self.position_ticks = float(rest_ticks)
        self.goal_ticks = float(rest_ticks)
        self.speed = float(speed_ticks_per_s)

    def step(self, dt_s: float) -> None:
        """Constant-velocity ramp towards the goal (the profile's acceleration is neglected)."""
        err = self.goal_ticks - self.position_ticks
        reach = self.speed * dt_s
        self.position_ticks = (
            self.goal_ticks
            if abs(err) <= reach
            else self.position_ticks + (reach if err > 0 else -reach)
        )

    @property
    def present_ticks(self) -> int:
        """Encoder position, whole ticks."""
        return round(self.position_ticks)


class TwinMotorBus:
    """:class:`rig.interfaces.MotorBus` of the twin."""

    def __init__(self, world: World) -> None:
        self._world = world
        self._started = False
        cfg = world.cfg.motor
        lo, hi = cfg.safe_travel_mm
        self._lo_ticks = float(ticks_from_mm(lo, cfg))
        self._hi_ticks = float(ticks_from_mm(hi, cfg))

    @property
    def rest_ticks(self) -> tuple[int, int]:
        """Absolute (flexor, extensor) ticks of the rest pose (read at start)."""
        return self._world.flexor.rest_ticks, self._world.extensor.rest_ticks

    def start(self) -> None:
        """Torque on at the present position (the rest pose)."""
        self._world.advance_to_now()
        self._started = True

    def write_goal(self, flexor_ticks: int, extensor_ticks: int) -> MotorCommand:
        """Send goals in tendon ticks from rest (positive closes), clamped to the safe travel."""
        if not self._started:
            raise RuntimeError("motors: write_goal before start()")
        w = self._world
        w.advance_to_now()
        sent = []
        clamped = False
        for axis, goal in ((w.flexor, flexor_ticks), (w.extensor, extensor_ticks)):
            rel = float(goal)
            rel_c = min(max(rel, self._lo_ticks), self._hi_ticks)
            clamped |= rel_c != rel
            ticks = int(np.trunc(rel_c))
            axis.goal_ticks = float(axis.rest_ticks + ticks)
            sent.append(ticks)
        return MotorCommand(w.clock.now_ns(), sent[0], sent[1], clamped)

    def write_goal_mm(self, flexor_mm: float, extensor_mm: float) -> MotorCommand:
        """Convenience: goals as tendon travel from rest (mm), rounded to ticks."""
        cfg = self._world.cfg.motor
        return self.write_goal(
            round(float(ticks_from_mm(flexor_mm, cfg))),
            round(float(ticks_from_mm(extensor_mm, cfg))),
        )

    def read_state(self) -> MotorState:
        """One sync read: positions with +-1 tick noise, load as the XL430 estimates it."""
        w = self._world
        w.advance_to_now()
        now = w.clock.now_ns()
        sent = w.motor_latency.receive_ns(now) - now
        t_dev = max(now - sent, w.t0_ns)
        noise = w.motor_read_noise()
        return MotorState(
            device_time_ms=w.motor_clock.read(t_dev),
            host_time_ns=now,
            flexor_ticks=w.flexor.present_ticks - w.flexor.rest_ticks + noise[0],
            extensor_ticks=w.extensor.present_ticks - w.extensor.rest_ticks + noise[1],
            # Flexor pulls in its positive direction; the extensor holds back against it.
            flexor_load=w.flexor_load.read(w.rng["load"]),
            extensor_load=-w.extensor_load.read(w.rng["load"]),
        )

    def travel_mm(self) -> tuple[float, float]:
        """True tendon travel from rest (flexor taken up, extensor released), mm."""
        w = self._world
        cfg = w.cfg.motor
        return (
            float(mm_from_ticks(w.flexor.present_ticks - w.flexor.rest_ticks, cfg)),
            float(mm_from_ticks(w.extensor.present_ticks - w.extensor.rest_ticks, cfg)),
        )

    def stop(self) -> None:
        """Torque off; safe to call twice."""
        self._started = False
