"""Model-based control of the finger chain on its rigid-body dynamics (thesis ch. IV): joint-space
computed torque, task-space tracking and the tendon-driven law, each simulated against a plant of
:mod:`rig.dynamics` by :func:`~rig.controllers.chain.loop.run_loop`. See docs/controllers.md,
"Chain dynamics"."""
