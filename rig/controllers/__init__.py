"""Controllers that run on the rig (or on the twin through the same interfaces).

Each controller module exposes ``run_closed_loop(params, rig_cfg, seed) -> ControlRun`` so the
runner (:mod:`pipeline.control`, ``make control ARGS="controller=<name>"``) can start any of
them from ``configs/controller/<name>.yaml`` and plot what they return. Safety pieces every
controller uses live in :mod:`rig.controllers.safety`. Three families:

* :mod:`rig.controllers.chain`: model-based control on the chain's rigid-body dynamics;
* :mod:`rig.controllers.feedback`: loops fed by the live estimator on a rig;
* :mod:`rig.controllers.grasp`: anti-slip grasping with the tactile pad.

Twin-only scenarios (the chain's closed-loop simulation, the bottle world) live with the twin
in :mod:`rig.twin`.
"""
