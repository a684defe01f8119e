"""Controllers that run on the rig (or on the twin through the same interfaces).

Each controller module exposes ``run_closed_loop(params, rig_cfg, seed) -> ControlRun`` so the
runner (:mod:`pipeline.control`, ``make control ARGS="controller=<name>"``) can start any of
them from ``configs/controller/<name>.yaml`` and plot what they return. Safety pieces every
controller uses live in :mod:`rig.controllers.safety`.
"""
