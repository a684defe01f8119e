"""Drive a twin (or any) rig through a quick total-angle sweep: tests, the twin report, capture.

See docs/design.md, "The digital twin" (``run_sweep``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from rig.interfaces import BoardSample, ColorFrame, Rig
from rig.kinematics import tendon_commands_from_total, ticks_from_mm


@dataclass
class SweepResult:
    """What a sweep produced: device samples as read, and the twin's truth records."""

    board: list[BoardSample] = field(default_factory=list)
    frames: list[ColorFrame] = field(default_factory=list)
    truth: list[dict[str, Any]] = field(default_factory=list)
    #: Commanded total angle at each truth step (deg), NaN before the first command.
    commanded_total_deg: list[float] = field(default_factory=list)

    def steps(self, key: str) -> np.ndarray:
        """One truth field over the physics steps as an array."""
        return np.asarray([r[key] for r in self.truth if r["source"] == "step"])

    def board_counts(self) -> np.ndarray:
        """Photodiode counts at each truth step, matched by board device time (NaN if unread)."""
        by_time = {s.device_time_us: s.photodiode_counts for s in self.board}
        return np.asarray(
            [by_time.get(t, np.nan) for t in self.steps("board_device_time_us")], dtype=float
        )


def run_sweep(
    rig: Rig,
    totals_deg: ArrayLike,
    dwell_s: float,
    control_hz: float,
    *,
    read_camera: bool = False,
    surface: str | None = None,
    stage_mm: ArrayLike | None = None,
    start: bool = True,
) -> SweepResult:
    """Command each total angle in turn (thesis ch. V protocol), dwelling ``dwell_s`` at each.

    Tendon commands come from :func:`rig.kinematics.tendon_commands_from_total`, relative to the
    rest pose read at start. With ``stage_mm`` (same length as ``totals_deg``) the stage is moved
    too, so a press can be driven the same way.

    Parameters
    ----------
    rig
        A rig; ``rig.start()`` is called when ``start`` (and ``rig.stop()`` is never called).
    totals_deg
        Sequence of commanded total angles, deg.
    dwell_s
        Time at each command, s.
    control_hz
        Rate of the control loop (motor writes and reads, board and camera reads).
    """
    if start:
        rig.start()
    motor_cfg = getattr(getattr(rig, "world", None), "cfg", None)
    motor_cfg = motor_cfg.motor if motor_cfg is not None else None
    if surface is not None:
        rig.stage.set_surface(surface)
    out = SweepResult()
    totals = np.atleast_1d(np.asarray(totals_deg, dtype=float))
    stage = None if stage_mm is None else np.atleast_1d(np.asarray(stage_mm, dtype=float))
    _, flexor_mm, extensor_mm = tendon_commands_from_total(totals)
    period_ns = round(1e9 / control_hz)
    n_ticks = max(1, round(dwell_s * control_hz))
    t = rig.clock.now_ns()
    commanded = float("nan")

    def drain() -> None:
        out.board.extend(rig.board.read())
        while read_camera and (frame := rig.camera.read(timeout_s=0)) is not None:
            out.frames.append(frame)
        if rig.truth is not None:
            new = rig.truth()
            out.truth.extend(new)
            out.commanded_total_deg.extend(commanded for r in new if r["source"] == "step")

    for i, total in enumerate(totals):
        rig.motors.write_goal(
            round(float(ticks_from_mm(flexor_mm[i], motor_cfg))),
            round(float(ticks_from_mm(extensor_mm[i], motor_cfg))),
        )
        if stage is not None:
            rig.stage.move_to(float(stage[i]))
        commanded = float(total)
        for _ in range(n_ticks):
            t += period_ns
            rig.clock.sleep_until_ns(t)
            rig.motors.read_state()
            drain()
    return out
