"""The twin's jaws of the two-finger gripper (the grasp loop's :class:`rig.gripper.Gripper`).

See docs/controllers.md, "Anti-slip grasping".
"""

from __future__ import annotations

import math

from rig.config import GripperConfig
from rig.gripper import GripperTimeout, check_stroke


class TwinGripper:
    """The twin's jaws: move towards the commanded distance at ``rig.gripper.speed_mm_s``.

    ``silent_after_s`` injects the fault of a gripper that stops answering: from then on
    :meth:`move` and :meth:`position_mm` raise :class:`GripperTimeout` and the jaws keep their
    last target (a real 2F-85 finishes its last motion and holds).
    """

    def __init__(self, cfg: GripperConfig, distance_mm: float) -> None:
        check_stroke(distance_mm, cfg.stroke_mm, cfg.model)
        self.cfg = cfg
        self.distance_mm = float(distance_mm)
        self.target_mm = float(distance_mm)
        self.t_s = 0.0
        self.silent_after_s = math.inf

    def _answer(self) -> None:
        if self.t_s >= self.silent_after_s:
            raise GripperTimeout(f"{self.cfg.model}: no answer since t={self.silent_after_s:.2f} s")

    def move(self, distance_mm: float) -> None:
        check_stroke(distance_mm, self.cfg.stroke_mm, self.cfg.model)
        self._answer()
        self.target_mm = float(distance_mm)

    def position_mm(self) -> float:
        self._answer()
        return self.distance_mm

    def advance(self, dt_s: float) -> None:
        """Move the jaws on by ``dt_s`` (rate-limited)."""
        self.t_s += dt_s
        step = self.cfg.speed_mm_s * dt_s
        self.distance_mm += max(-step, min(step, self.target_mm - self.distance_mm))
