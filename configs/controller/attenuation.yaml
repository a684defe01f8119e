# Contact force by light attenuation (ch. VI 3.2, Figures 64-65): a P controller drives the stage
# until 10, 20 and 25 % of the pre-contact light is lost; the resulting force is reported.
name: attenuation
module: feedback.contact_force
params:
  mode: attenuation
  targets: [0.10, 0.20, 0.25]
  hold_s: 8.0
  posture_total_deg: 30.0
  surface: hard
  kp: 20.0          # mm/s of stage travel per unit attenuation error
  rate_hz: 50.0
  settle_s: 2.0
  rest_s: 1.0
