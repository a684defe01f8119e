# The stick / pre-slip / slip test of ch. I 3 (Figs. 6-7) on the twin: the loading machine
# presses an indenter onto the pad to an initial normal force, then moves it sideways at a
# uniform speed. The pad's ridge (rig.tactile.materials: lateral stiffness) carries the
# indenter through a LuGre contact until it breaks away and springs back, again and again.
# `python -m pipeline.tactile.report` (make tactile-report) runs every material x indenter x
# force below and scores the phase classifier (rig.tactile.classifier) and the baseline
# against the twin's truth: reports/tactile/metrics.json.
stage_speed_mm_s: 1.0        # "slow x-axis motion" at uniform velocity (assumed value)
rest_s: 0.5                  # pressed and still before the motion starts (assumed)
duration_s: 12.0             # assumed: several stick-slip cycles per case
dt_s: 0.001
# The three conditions Figs. 6b-d vary (values assumed; the thesis prints none):
materials: [dragon_skin_10, mold_star_20t]
normal_forces_n: [1.0, 2.0, 3.0]   # inside the pad's linear 1-5 N
# Indenter surfaces (assumed): friction against the silicone, static and sliding.
indenters:
  rod: {mu_static: 0.8, mu_coulomb: 0.4}
  flat: {mu_static: 1.0, mu_coulomb: 0.6}
  round: {mu_static: 0.6, mu_coulomb: 0.35}
# Contact between indenter and ridge tip (LuGre micro-bristles, assumed): stiffness, damping,
# Stribeck velocity.
contact_stiffness_n_per_mm: 50.0
contact_damping_n_s_per_mm: 0.2
stribeck_velocity_mm_s: 2.0
# Truth: the share of the stage's motion that slides at the contact (beyond the contact
# bristles' elastic give).
# stick below pre_slip_share; pre-slip up to slip_share; slip at or above it (the ridge no
# longer follows the indenter: it springs back).
pre_slip_share: 0.2
slip_share: 1.0
# Scoring: a slip detected within this of a true slip onset counts as found (its delay is the
# latency); slip detections that start outside every true slip window are false alarms.
match_window_s: 0.3
# Sample-by-sample scoring allows this lag between the truth and a real-time label (about
# twice the 3 Hz pad's time constant, 53 ms): nothing reading the pad can be faster.
label_tolerance_s: 0.1
