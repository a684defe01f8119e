"""The two-finger gripper the grasp loop commands by jaw distance (thesis ch. II 4.2).

:class:`Gripper` is the interface (``move(distance_mm)``, ``position_mm()``) that
:class:`rig.twin.gripper.TwinGripper` and :class:`rig.hardware.robotiq.Robotiq2F85` implement;
both refuse a distance beyond ``rig.gripper.stroke_mm`` (:func:`check_stroke`) before anything
moves. See docs/controllers.md, "Anti-slip grasping and the tactile pad" (Safety).
"""

from __future__ import annotations

import math
from typing import Protocol


class GripperError(RuntimeError):
    """The gripper cannot be driven any further (the loop stops, the jaws stay where they are)."""


class GripperTimeout(GripperError):
    """The gripper stopped answering."""


class GripperCommandError(GripperError, ValueError):
    """A command the gripper must not be sent (beyond its stroke, not finite)."""


class Gripper(Protocol):
    """Jaw-distance interface of a two-finger gripper."""

    def move(self, distance_mm: float) -> None:
        """Start moving the jaws to ``distance_mm`` (returns at once)."""
        ...

    def position_mm(self) -> float:
        """The jaws' measured distance now, mm."""
        ...


def check_stroke(
    distance_mm: float, stroke_mm: list[float] | tuple[float, float], model: str
) -> None:
    """Raise :class:`GripperCommandError` for a distance outside ``stroke_mm`` or not finite.

    Examples
    --------
    >>> check_stroke(40.0, [0.0, 85.0], "2F-85")
    >>> try:
    ...     check_stroke(90.0, [0.0, 85.0], "2F-85")
    ... except GripperCommandError as exc:
    ...     print(str(exc)[:51])
    2F-85: distance 90.000 mm is beyond the stroke [0.0
    """
    lo, hi = stroke_mm
    if not (math.isfinite(distance_mm) and lo <= distance_mm <= hi):
        raise GripperCommandError(
            f"{model}: distance {distance_mm:.3f} mm is beyond the stroke [{lo}, {hi}] mm "
            "(rig.gripper.stroke_mm); nothing sent"
        )
