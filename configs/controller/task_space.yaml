# Task-space control of the fingertip along the thesis's surface (ch. IV 2, eqs. 28-29, Figs. 31-35):
# `make control ARGS="controller=task_space"`. Module: rig/controllers/chain/task_space.py.
name: task_space
module: chain.task_space
params:
  # z = p1 x^2 + p2 x + p3 in the thesis frame, metres (Fig. 32). The thesis frame is the base frame
  # turned half a turn about x (its z points to the palm), which puts x = 17.5-32.5 mm of the
  # surface in reach (see rig/controllers/chain/task_space.py); 20 -> 30 -> 20 mm keeps a margin.
  surface_p: [-13.7, 0.003053, 0.072]
  x_range_m: [0.020, 0.030]    # assumed: the thesis gives no range (Figs. 32-35)
  # Sideways excursion out and back (uses the abduction joint); 0 keeps the flexion plane.
  y_amplitude_m: 0.0
  period_s: 3.0
  settle_s: 0.3
  duration_s: 3.3
  # Triple pole at 50 rad/s per task axis; ki_1_s3: 0 gives the thesis's PD law (eq. 28).
  kp_1_s2: 7500.0
  kv_1_s: 150.0
  ki_1_s3: 125000.0
  # The fourth joint is redundant for a 3-D tip position: its self-motion is pushed away from the
  # joint limits (barrier gain kn) and damped (dn). posture_deg seeds the start-pose search.
  kn_1_s2: 25.0
  dn_1_s: 10.0
  posture_deg: [0.0, 76.0, 56.0, 58.0]
  control_hz: 500.0
  substeps: 1
  plant_mass_error: 0.05
  watchdog_timeout_s: 0.01
  range_margin_deg: 0.5
  feedback_fault: null
  # The report's tendon check: a step's joint torque counts as one two pulling tendons (0-5 N)
  # give when the closest tensions miss it by at most this share of its size (assumed).
  tendon_tolerance_frac: 0.05
