# Contact force by the force estimate: hold 1, 2 and 2.5 N at the tip using the live force model
# (tared at the posture before contact); the hard surface gives 3 N at the full 4 mm press, the
# thesis's largest tip force, so 2.5 N leaves the loop room to correct the estimate's error.
name: force
module: feedback.contact_force
params:
  mode: force
  model: models/force_n/latest
  targets: [1.0, 2.0, 2.5]
  hold_s: 8.0
  posture_total_deg: 27.0   # MCP 10 deg, the press posture of the mixed protocol (in the model's range)
  surface: hard
  kp: 1.0           # mm/s of stage travel per N of force error
  tare: true
  rate_hz: 50.0
  settle_s: 2.0
  rest_s: 1.0
