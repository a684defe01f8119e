"""The grasping twin: a bottle between the tactile pad and a finger pad, filled with pebbles.

The thesis's bottle experiment (ch. II 4.2), numpy only: :class:`BottleWorld` steps the jaws
(:class:`rig.twin.gripper.TwinGripper`), the squeeze ``F_n = k (contact_distance - distance)``,
the bottle's mass and the pebbles' push (:class:`rig.grasp_model.BottleScenario`), the two
LuGre pads (:class:`rig.twin.lugre.GraspContact`) and the tactile pad
(:class:`rig.twin.tactile.TactileSensor`). Nothing in the loop reads the normal force. The
bottle is dropped once it has slipped further than the pad is long. See docs/controllers.md,
"Anti-slip grasping and the tactile pad".
"""

from __future__ import annotations

import numpy as np

from rig.config import ConfigError, GripperConfig, RigConfig, TactileConfig
from rig.grasp_model import BottleScenario
from rig.twin.gripper import TwinGripper
from rig.twin.lugre import GraspContact, LuGreParams
from rig.twin.tactile import TactileSensor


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

    @classmethod
    def for_rig(cls, scenario: BottleScenario, rig_cfg: RigConfig, seed: int) -> BottleWorld:
        """The world of ``rig_cfg``'s pad and gripper, its sensor noise seeded by ``seed`` (the
        grasp loop's ``make_world``)."""
        if rig_cfg.tactile is None or rig_cfg.gripper is None:
            raise ConfigError("rig.tactile, rig.gripper: the bottle world needs both")
        return cls(scenario, rig_cfg.tactile, rig_cfg.gripper, np.random.default_rng(seed))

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
