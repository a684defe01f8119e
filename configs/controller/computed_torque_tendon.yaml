# Computed torque through the two tendons (rig/controllers/chain/computed_torque_tendon.py):
# `make control ARGS="controller=computed_torque_tendon"`. Eq. 27 on the two tendon excursions,
# with tensions that only pull (0-5 N, ch. VI 2), on the chain with the twin's hood springs; the
# joint-torque law drives the same plant along the same reference in the same run, for comparison.
name: computed_torque_tendon
module: chain.computed_torque_tendon
params:
  # Start and end postures: where the tendons, at the travels the protocols command for these
  # totals, hold the sprung chain (its DIP rests below 0 for totals under about 45 deg, so the
  # thesis's Fig. 30 start at the straight pose is not one two tendons can hold). assumed.
  start_total_deg: 60.0
  end_total_deg: 90.0
  settle_s: 0.3
  move_s: 1.2
  duration_s: 1.8
  # Triple pole at 50 rad/s on each tendon excursion, as computed_torque.yaml on each joint
  # (without its integral term: ki_1_s3 acts on the excursions when set).
  kp_1_s2: 7500.0
  kv_1_s: 150.0
  ki_1_s3: 0.0
  control_hz: 500.0
  substeps: 1
  plant_mass_error: 0.05
  watchdog_timeout_s: 0.01
  range_margin_deg: 0.5
  feedback_fault: null
  # A step's torque counts as one two pulling tendons give when the closest tensions miss it by
  # at most this share of its size (assumed).
  tendon_tolerance_frac: 0.05
