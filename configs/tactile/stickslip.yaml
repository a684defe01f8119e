# The stick / pre-slip / slip test of ch. I 3 (Figs. 6-7) on the twin: the loading machine
# presses an indenter onto the pad to an initial normal force, holds that height and moves it
# sideways at a uniform speed. The pad's ridge (rig.tactile.materials: lateral and normal
# stiffness) carries the indenter through a LuGre contact, stuck from loading to the largest
# displacement without slip (Fig. 6a steps 1-4); then it breaks away once, and the normal
# force falls to 0 as the indenter slides off the ridge (steps 4-6).
# `python -m pipeline.tactile.report` (make tactile-report) runs every material x indenter x
# force below and scores the phase classifier (rig.tactile.classifier) and the baseline
# against the twin's truth: reports/tactile/metrics.json.
stage_speed_mm_s: 1.0        # "slow x-axis motion" at uniform velocity (assumed value)
rest_s: 0.5                  # pressed and still before the motion starts (assumed)
duration_s: 12.0             # the longest a case may take to break away (assumed)
dt_s: 0.001
# The three conditions Figs. 6b-d vary (values assumed; the thesis prints none):
materials: [dragon_skin_10, mold_star_20t]
normal_forces_n: [1.0, 2.0, 3.0]   # inside the pad's linear 1-5 N
# Indenter surfaces (assumed): friction against the silicone, static and sliding.
indenters:
  rod: {mu_static: 0.8, mu_coulomb: 0.4}
  flat: {mu_static: 1.0, mu_coulomb: 0.6}
  round: {mu_static: 0.6, mu_coulomb: 0.35}
# Contact between indenter and ridge tip (LuGre micro-bristles of the silicone, assumed):
# stiffness, damping, Stribeck velocity. A soft contact (5 N/mm) creeps over a tenth of a mm
# before it breaks away: the pre-slip. A Stribeck velocity below the stage's speed lets the
# broken contact slide on at the Coulomb level instead of re-sticking (Fig. 6: one
# breakaway).
contact_stiffness_n_per_mm: 5.0
contact_damping_n_s_per_mm: 0.2
stribeck_velocity_mm_s: 0.2
# Truth: the share of the stage's motion that slides at the contact (beyond the contact
# bristles' elastic give).
# stick below pre_slip_share; pre-slip up to slip_share; slip at or above it (the ridge no
# longer follows the indenter: it springs back).
pre_slip_share: 0.2
slip_share: 1.0
# The ridge top's width the indenter slides across before it has left the ridge (assumed: a
# finger-sized ridge): the normal force falls from its press to 0 over this slide.
contact_length_mm: 2.0
# The test goes on this long after the contact is lost: the ridge springs back (three of its
# c_r / k_r ~ 50 ms) while the 3 Hz pad follows (53 ms); then nothing touches the pad.
release_tail_s: 0.15
# Scoring: a slip detected within this of a true slip onset counts as found (its delay is the
# latency); slip detections that start outside every true slip window are false alarms.
match_window_s: 0.3
# Sample-by-sample scoring allows this lag between the truth and a real-time label (about
# twice the 3 Hz pad's time constant, 53 ms): nothing reading the pad can be faster.
label_tolerance_s: 0.1
# The held-out fit (make tactile-report): the classifier's thresholds (rig.tactile.classifier
# keys) searched over these values on the training cases of each fold, leaving one material,
# one indenter or one initial force out; the other keys keep the rig's value. (a search
# space, not rig numbers)
threshold_grid:
  slope_window_s: [0.1, 0.2]
  pre_slip_fraction: [0.6, 0.75, 0.9, 0.95]
  slip_rise_fraction: [0.01, 0.02, 0.05]
  slip_exit_fraction: [0.02, 0.1, 0.3]
  floor_per_s: [0.005, 0.01, 0.02, 0.04]
