# The thesis's simple slip compensation (ch. I 3, Fig. 8; the orange curve of ch. II Fig. 17) on
# the twin's bottle experiment: when the pad's deformation grows between two readings, the
# jaw distance closes by the same amount (u -= gain * dz), at 6 Hz, from intensity alone.
name: grasp_slip
module: grasp.anti_slip
params:
  controller: slip
  scenario: bottle
  duration_s: 25.0
  dt_s: 0.001
  slip:
    gain: 1.0                 # the jaws close by the slip the pad saw (seed)
    deadband: 0.005           # mm: growth below ~4x the averaged sensor noise is not slip (assumed)
    gate_on_phase: true       # only while the classifier reports pre-slip or slip (ch. I 3)
  bottle:
    mass0_kg: 0.3
    mass_final_kg: 0.5
    pour_start_s: 2.0
    pour_duration_s: 20.0       # 10 g/s: 300 -> 500 g over the thesis's ~20 s (derived)
    impact_mass_kg: 0.01
    impact_height_m: 0.15
    impact_duration_s: 0.02
    stream_ramp_s: 1.0
    impact_settle_s: 1.0
    contact_distance_mm: 70.0
    initial_distance_mm: 69.455   # grasp_mrac.yaml: holds 500 g at rest (derived)
  reference:
    # Eq. 7's reference model, for the MRAC and for scoring every controller's tracking.
    # b_m = a_m: with x_I = -x the reference relaxes towards the slip already measured,
    # x_m' = a_m (x_m - x), so e = x - x_m is the slip *rate* seen through a 1/|a_m| lag -- the
    # thesis's objective x' -> 0, not x -> 0, which no grip can undo (assumed design).
    a_m: -2.0
    b_m: -2.0
  slip_alarm_close_mm: 0.2
  classifier_window_s: 1.0
  watchdog:
    timeout_s: 0.1
    max_invalid: 3
