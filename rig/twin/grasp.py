"""The grasping twin: a bottle between the tactile pad and a finger pad, filled with pebbles.

The thesis's bottle experiment (ch. II 4.2): the sensor on one jaw of a 2F-85, the jaw distance
commanded. Numpy only. One physics step (:meth:`BottleWorld.step`, 1 kHz by default) moves:

- the jaws towards the commanded distance (:class:`rig.controllers.grasp.gripper.TwinGripper`); the
  normal force is the squeeze past the distance where both pads touch the bottle,
  ``F_n = k (contact_distance - distance)`` with ``k = rig.gripper.pad_normal_stiffness_n_per_mm``;
- the bottle's mass: ``mass0_kg`` until ``pour_start_s``, then a first lump of pebbles whose
  fall gives an impact (a half-sine force pulse carrying the lump's momentum), then a steady
  stream up to ``mass_final_kg`` over ``pour_duration_s`` whose momentum also pushes down;
- the LuGre contact of the sensor pad and of the other jaw's finger pad
  (``rig.gripper.finger_contact``), and the bottle's slip
  (:class:`rig.controllers.grasp.lugre.GraspContact`);
- the tactile pad (:class:`rig.controllers.grasp.tactile.TactileSensor`), which sees its own bristle
  deflection and the normal force. Nothing in the loop reads that force.

The bottle is dropped once it has slipped further than the pad is long.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rig.config import GripperConfig, TactileConfig
from rig.controllers.grasp.gripper import TwinGripper
from rig.controllers.grasp.lugre import GRAVITY_M_S2, GraspContact, LuGreParams
from rig.controllers.grasp.tactile import TactileSensor


@dataclass
class BottleScenario:
    """The thesis's bottle experiment: weight added up to 500 g.

    Every value comes from ``params.bottle`` of ``configs/controller/grasp_*.yaml``.
    """

    #: Bottle mass at the start (Fig. 7: 300 g).
    mass0_kg: float = field(metadata={"gt": 0.0})
    #: Mass once all pebbles are in (ch. II 4.2: up to 500 g).
    mass_final_kg: float = field(metadata={"gt": 0.0})
    pour_start_s: float = field(metadata={"ge": 0.0})
    pour_duration_s: float = field(metadata={"gt": 0.0})
    #: First lump of pebbles, the height it falls, and how long its impact lasts.
    impact_mass_kg: float = field(metadata={"ge": 0.0})
    impact_height_m: float = field(metadata={"ge": 0.0})
    impact_duration_s: float = field(metadata={"gt": 0.0})
    #: The stream thins out over its last this many seconds.
    stream_ramp_s: float = field(metadata={"ge": 0.0})
    #: Time after the impact before "after the first impact" figures are taken.
    impact_settle_s: float = field(metadata={"ge": 0.0})
    #: Jaw distance at which both pads just touch the bottle, mm.
    contact_distance_mm: float = field(metadata={"gt": 0.0})
    #: Jaw distance when the run starts (the grasp before any control), mm.
    initial_distance_mm: float = field(metadata={"gt": 0.0})

    def __validate__(self, path: str) -> None:
        from rig.config import ConfigError

        if self.initial_distance_mm >= self.contact_distance_mm:
            raise ConfigError(
                f"{path}.initial_distance_mm: {self.initial_distance_mm} does not squeeze the "
                f"bottle (contact_distance_mm {self.contact_distance_mm})"
            )
        if self.mass_final_kg < self.mass0_kg + self.impact_mass_kg:
            raise ConfigError(
                f"{path}.mass_final_kg: {self.mass_final_kg} is below mass0_kg + "
                f"impact_mass_kg ({self.mass0_kg + self.impact_mass_kg})"
            )

    @property
    def impact_end_s(self) -> float:
        """When the first lump's impact is over."""
        return self.pour_start_s + self.impact_duration_s

    def mass_and_push(self, t_s: float) -> tuple[float, float]:
        """``(mass in kg, downward push of the falling pebbles in N)`` at ``t_s``."""
        t0 = self.pour_start_s
        if t_s < t0:
            return self.mass0_kg, 0.0
        v_fall = math.sqrt(2.0 * GRAVITY_M_S2 * self.impact_height_m)
        mass = self.mass0_kg + self.impact_mass_kg
        push = 0.0
        if t_s < t0 + self.impact_duration_s:
            # Half-sine pulse whose integral is the lump's momentum m v.
            phase = math.pi * (t_s - t0) / self.impact_duration_s
            push += self.impact_mass_kg * v_fall * math.pi / (2.0 * self.impact_duration_s)
            push *= math.sin(phase)
        stream_kg = self.mass_final_kg - self.mass0_kg - self.impact_mass_kg
        # The stream thins out over its last ramp (cosine), so it does not stop with a jolt.
        dur, ramp = self.pour_duration_s, min(self.stream_ramp_s, self.pour_duration_s)
        rate0 = stream_kg / (dur - 0.5 * ramp)
        tau = t_s - t0
        if tau < dur - ramp:
            mass += rate0 * tau
            rate = rate0
        elif tau < dur:
            tp = tau - (dur - ramp)
            mass += rate0 * (
                dur - ramp + 0.5 * tp + ramp / (2.0 * math.pi) * math.sin(math.pi * tp / ramp)
            )
            rate = rate0 * 0.5 * (1.0 + math.cos(math.pi * tp / ramp))
        else:
            mass += stream_kg
            rate = 0.0
        push += rate * v_fall  # momentum flux of the stream
        return mass, push


class BottleWorld:
    """Jaws + bottle + LuGre pads + tactile pad, advanced by fixed steps.

    Parameters
    ----------
    scenario
        :class:`BottleScenario`.
    tactile, gripper
        ``rig.tactile`` and ``rig.gripper``.
    rng
        Source of sensor noise.
    """

    def __init__(
        self,
        scenario: BottleScenario,
        tactile: TactileConfig,
        gripper: GripperConfig,
        rng: np.random.Generator,
    ) -> None:
        self.scenario = scenario
        self.tactile_cfg = tactile
        self.gripper_cfg = gripper
        self.rng = rng
        self.contact = GraspContact(
            LuGreParams.from_config(tactile.contact),
            other=LuGreParams.from_config(gripper.finger_contact),
        )
        self.sensor = TactileSensor(tactile, rng)
        self.gripper = TwinGripper(gripper, scenario.initial_distance_mm)
        self.t_s = 0.0
        self.mass_kg, self.push_n = scenario.mass_and_push(0.0)
        # Start from rest on the bristles, as after a settled grasp.
        self.contact.settle(self.mass_kg)
        self.sensor.advance(0.0, 1.0, self.grip_n, self.contact.z_m * 1e3)
        self.dropped = False

    @property
    def grip_n(self) -> float:
        """Normal force of the squeeze now, N (the twin's truth; the loop never reads it)."""
        squeeze = self.scenario.contact_distance_mm - self.gripper.distance_mm
        return self.gripper_cfg.pad_normal_stiffness_n_per_mm * max(squeeze, 0.0)

    def step(self, dt_s: float) -> None:
        """Advance by ``dt_s``; the jaws move towards their last command."""
        self.t_s += dt_s
        self.gripper.advance(dt_s)
        self.mass_kg, self.push_n = self.scenario.mass_and_push(self.t_s)
        grip = self.grip_n
        self.contact.step(dt_s, self.mass_kg, grip, self.push_n)
        self.sensor.advance(self.t_s, dt_s, grip, self.contact.z_m * 1e3)
        if self.contact.slip_m * 1e3 > self.tactile_cfg.pad_length_mm:
            self.dropped = True
