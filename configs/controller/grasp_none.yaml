# The bottle experiment without control (the yellow curve of ch. II Fig. 17): the initial grip
# is held while pebbles are poured in; the seed's bottle slipped and dropped after ~20 s.
name: grasp_none
module: grasp
params:
  controller: none
  scenario: bottle
  duration_s: 25.0
  dt_s: 0.001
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
