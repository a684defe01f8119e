"""A two-finger gripper commanded by jaw distance, as the thesis drove its 2F-85 (ch. II 4.2).

Numpy-free. :class:`Gripper` is what the grasp loop talks to: ``move(distance_mm)`` and
``position_mm()``. Two implement it: :class:`TwinGripper` here (the twin's jaws, rate-limited at
``rig.gripper.speed_mm_s``) and :class:`rig.hardware.robotiq.Robotiq2F85` (the real gripper over
Modbus RTU). Both refuse a distance outside ``rig.gripper.stroke_mm`` with
:class:`GripperCommandError` before anything moves, and raise :class:`GripperTimeout` when the
gripper stops answering; the loop then stops with the jaws where they are (opening would drop
the object) and keeps what it recorded.
"""

from __future__ import annotations

import math
from typing import Protocol

from rig.config import GripperConfig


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
