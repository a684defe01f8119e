# The goals the evaluation report (`make evaluate`, reports/<run>/report.md) checks: the ones that
# stand. Read by pipeline/evaluate/goals.py (every key checked at load); each check's cells are
# marked met / NOT met with the goal value beside them, and `make all` prints them.

# A new session after its calibration routine, as the rig runs it (docs/session_calibration.md,
# "Accuracy on the daily path"): each leave-one-session-out model on its unseen session,
# calibrated on the session's routine, scored against the twin's truth on the rows after it.
daily_path:
  source: docs/session_calibration.md, Accuracy on the daily path
  mode: camera                  # the routine's labels the goal is set for
  targets: [theta_total_deg, theta_dip_deg, theta_pip_deg, theta_mcp_deg]
  max_rmse_deg: 0.5             # total and each joint, against the truth
  coverage_95: [0.90, 0.98]     # share of the truth inside the 95 % interval
  min_valid_fraction: 0.99      # rows the exported estimator flags valid

# Calibration by touch, no camera (docs/session_calibration.md, "Calibration by touch"): each
# leave-one-session-out model calibrated on a touch routine of its unseen session's mounting,
# scored against the twin's truth on the session's rows after its own routine.
touch:
  source: docs/session_calibration.md, Calibration by touch
  max_total_rmse_deg: 2.85      # half the thesis's 5.69 deg on an unseen session (ch. V 4.2)
  max_joint_rmse_deg: 4.0       # DIP, PIP and MCP each
  coverage_95: [0.90, 0.98]
  min_valid_fraction: 0.99

# Every target's 95 % interval on both protocols (docs/design.md §7): the uncalibrated model's
# interval, the truth inside it (the labels where there is no truth).
coverage:
  source: docs/design.md, section 7
  coverage_95: [0.90, 0.98]

# fibercal against every baseline on the total angle, both protocols (docs/design.md §7), vs the
# camera labels as the baselines are trained.
baselines:
  source: docs/design.md, section 7
  target: theta_total_deg
  protocols: [random, loso]

# The thesis's comparison on an unseen session (ch. V 4.2, 5.69 deg): fibercal as deployed,
# calibrated on each session's routine, at most this share of the thesis recipe retrained here,
# on the same rows after the routine, against the camera labels (docs/session_calibration.md:
# half the thesis's unseen-session error).
thesis_unseen:
  source: docs/session_calibration.md, half the thesis's unseen-session error
  modes: [camera]
  max_ratio: 0.5

# Context, not checks: the first design targets, the uncalibrated model's total-angle RMSE over
# the thesis recipe's, on the random split (which tests on sessions it trained on) and on unseen
# sessions. Reported as ratios without a verdict.
first_design_targets:
  random: 0.7
  loso: 0.5
