"""The digital twin of the rig (``rig=twin``): the hardware's interfaces, on simulated time.

:func:`make_twin_rig` builds a :class:`rig.interfaces.Rig` whose devices share one
:class:`~rig.twin.world.World`, integrated lazily up to ``rig.clock.now_ns()`` whenever a device is
read; nothing sleeps. ``rig.truth()`` returns the ground truth recorded since its last call.
Parameters: ``configs/rig/twin.yaml`` under ``twin:`` (typed by :mod:`rig.twin.config`). The
twin also holds the grasping plants the controllers are handed (:mod:`rig.twin.grasp`). See
docs/design.md, "The digital twin", and docs/twin.md.
"""

from __future__ import annotations

from rig.config import RigConfig
from rig.interfaces import Rig
from rig.twin.board import TwinSensorBoard
from rig.twin.camera import TwinCamera
from rig.twin.clocks import TwinClock
from rig.twin.contact import TwinStage
from rig.twin.drive import SweepResult, run_sweep
from rig.twin.motors import TwinMotorBus
from rig.twin.world import World

__all__ = ["SweepResult", "TwinClock", "World", "make_twin_rig", "run_sweep"]


def make_twin_rig(cfg: RigConfig) -> Rig:
    """The twin as a :class:`~rig.interfaces.Rig` (``kind="twin"``, ``truth`` set).

    Parameters
    ----------
    cfg
        A validated rig config (``load_rig_config("twin")`` or the composed ``rig`` node) whose
        ``twin`` is a :class:`~rig.twin.config.TwinConfig`; ``cfg.seed`` seeds everything.

    Examples
    --------
    >>> from rig.config import load_rig_config
    >>> rig = make_twin_rig(load_rig_config("twin"))
    >>> rig.kind, rig.clock.now_ns() == rig.clock.now_ns()
    ('twin', True)
    """
    clock = TwinClock()
    world = World(cfg, clock)
    rig = Rig(
        camera=TwinCamera(world),
        board=TwinSensorBoard(world),
        motors=TwinMotorBus(world),
        stage=TwinStage(world),
        clock=clock,
        kind="twin",
        truth=world.take_truth,
    )
    rig.world = world  # type: ignore[attr-defined]  # for tests and the twin report
    return rig
