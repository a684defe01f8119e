"""Model-based control of the finger chain on its rigid-body dynamics (thesis ch. IV): joint-space
computed torque and task-space tracking, simulated on the twin's chain
(:mod:`rig.twin.finger_chain`)."""
