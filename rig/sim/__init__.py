"""The digital twin of the rig (``rig=sim``): the hardware's interfaces, on simulated time.

:func:`make_sim_rig` builds a :class:`rig.interfaces.Rig` whose devices share one
:class:`~rig.sim.world.World`, integrated lazily up to ``rig.clock.now_ns()`` whenever a device is
read; nothing sleeps. ``rig.truth()`` returns the ground truth recorded since its last call.
Parameters: ``configs/rig/sim.yaml`` under ``sim:`` (typed by :mod:`rig.sim.config`).
"""

from __future__ import annotations

from rig.config import RigConfig
from rig.interfaces import Rig
from rig.sim.board import SimSensorBoard
from rig.sim.camera import SimCamera
from rig.sim.clocks import SimClock
from rig.sim.contact import SimStage
from rig.sim.drive import SweepResult, run_sweep
from rig.sim.motors import SimMotorBus
from rig.sim.world import World

__all__ = ["SimClock", "SweepResult", "World", "make_sim_rig", "run_sweep"]


def make_sim_rig(cfg: RigConfig) -> Rig:
    """The twin as a :class:`~rig.interfaces.Rig` (``kind="sim"``, ``truth`` set).

    Parameters
    ----------
    cfg
        A validated rig config (``load_rig_config("sim")`` or the composed ``rig`` node) whose
        ``sim`` is a :class:`~rig.sim.config.SimConfig`; ``cfg.seed`` seeds everything.

    Examples
    --------
    >>> from rig.config import load_rig_config
    >>> rig = make_sim_rig(load_rig_config("sim"))
    >>> rig.kind, rig.clock.now_ns() == rig.clock.now_ns()
    ('sim', True)
    """
    clock = SimClock()
    world = World(cfg, clock)
    rig = Rig(
        camera=SimCamera(world),
        board=SimSensorBoard(world),
        motors=SimMotorBus(world),
        stage=SimStage(world),
        clock=clock,
        kind="sim",
        truth=world.take_truth,
    )
    rig.world = world  # type: ignore[attr-defined]  # for tests and the twin report
    return rig
