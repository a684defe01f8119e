# The seed's simple slip compensation (ch. I 3, Fig. 8; the orange curve of ch. II Fig. 17) on
# the twin's bottle experiment: when the pad's deformation grows between two readings, the
# jaws are squeezed by the same distance (F += gain * pad_normal_stiffness * dz).
name: grasp_slip
module: grasp
params:
  controller: slip
  scenario: bottle
  duration_s: 25.0
  dt_s: 0.001
  slip:
    gain: 1.0                 # squeeze equals the slip the pad saw (seed)
    deadband: 0.005           # mm: growth below ~4x the averaged sensor noise is not slip (assumed)
  bottle:
    mass0_kg: 0.3
    mass_final_kg: 0.5
    pour_start_s: 2.0
    pour_duration_s: 20.0
    impact_mass_kg: 0.01
    impact_height_m: 0.15
    impact_duration_s: 0.02
    stream_ramp_s: 1.0
    impact_settle_s: 1.0
    initial_grip_n: 1.5
  watchdog:
    timeout_s: 0.1
    max_invalid: 3
