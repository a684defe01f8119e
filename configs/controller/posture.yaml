# Posture control (ch. V): track a staircase of total flexion with the live estimator as the only
# feedback; the twin's truth scores it. `make control ARGS="controller=posture"`.
name: posture
module: feedback.posture
params:
  model: models/theta_total_deg/latest
  setpoints_deg: [30.0, 60.0, 90.0, 45.0]
  hold_s: 4.0
  kp: 0.0           # P action limit-cycles against the sheath friction: integral only
  ki: 1.0
  rate_hz: 50.0
  settle_s: 2.0
  rest_s: 1.0
  # Run the camera-free calibration routine (s) after the rest and adapt the estimator in
  # memory (EstimatorLoop.calibrate); 0: the deployed model as it is. The report says which.
  calibrate_s: 0.0
  # A deliberate feed-forward error (deg), e.g. 8 to show the loop removing it; 0 for none.
  feedforward_bias_deg: 0.0
