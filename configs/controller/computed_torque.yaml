# Joint-space computed-torque control of the 4-joint chain (thesis ch. IV 2, eq. 27, Figs. 29-30):
# `make control ARGS="controller=computed_torque"`. Joints in the thesis's order: abduction
# (theta1), MCP (theta2), PIP (theta3), DIP (theta4). Module: rig/controllers/chain/computed_torque.py.
name: computed_torque
module: chain.computed_torque
params:
  # The thesis's trajectory (Fig. 30): theta1 = theta4 = 0, theta2 = theta3 from 0 to 10 deg.
  # Its timing is not given: a minimum-jerk move over move_s after settle_s at the start.
  start_deg: [0.0, 0.0, 0.0, 0.0]
  end_deg: [0.0, 10.0, 10.0, 0.0]
  settle_s: 0.3
  move_s: 1.2
  duration_s: 1.8
  # Triple closed-loop pole at 50 rad/s: Kp = 3 w^2, Kv = 3 w, Ki = w^3. The integral term is not
  # in the thesis's eq. 27 (ki_1_s3: 0 restores it): with a 28 g finger gravity dominates, and a
  # 5 % link-mass error alone costs the pure PD law 0.06-0.33 deg (rig.seed 0-2, mostly DIP).
  kp_1_s2: 7500.0
  kv_1_s: 150.0
  ki_1_s3: 125000.0
  control_hz: 500.0
  substeps: 1
  # The plant's link masses differ from the controller's model by up to +-5 % (seeded by
  # rig.seed): the 28 g total is the thesis's, its split over the links is assumed.
  plant_mass_error: 0.05
  # Stop the motors when no valid joint state arrived for this long.
  watchdog_timeout_s: 0.01
  # Stop when a joint is further than this past its hard stop (the model has no stops).
  range_margin_deg: 0.5
  # Inject a feedback fault to see the stop path: {kind: stale|invalid, start_s: 0.5}.
  feedback_fault: null
  # The report's tendon check: a step's joint torque counts as one two pulling tendons (0-5 N)
  # give when the closest tensions miss it by at most this share of its size (assumed).
  tendon_tolerance_frac: 0.05
