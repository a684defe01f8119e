# fibercal's default model: one trainbr network per target, on inputs the rig really measures.
#
# Angles: the network learns the correction to the nominal tendon kinematics on the path the
# joints close, the motors' travel less each tendon's stretch (prior: kinematics_stretch,
# rig.features.KinematicPrior; the stretch is the load change since rest times the fibre's
# 0.35 mm/N), from the tendon travels, the loading direction (sheath friction makes loading
# and unloading differ) and each tendon's stretch. The motors' present loads enter only as
# changes since the session's rest (the stretch): their absolute values carry the session's
# pre-tension and current-sense zero, which a new mounting moves outside any training range.
# Where it has no data it falls back to the geometry instead of extrapolating a tanh. On an unseen session the correction is weighted by what carried to
# the other held-out sessions after their camera routine (pipeline.train.session_shift,
# correction_weight_by; 0 on the calibrated twin: the prior and the session's curve are what
# transfer). The intensity ratio is left out of the angle models:
# on the calibrated twin the fibre is re-seated each session (bend loss differs by ~15 %), and
# with it the unseen-session RMSE rises (`make study-fibre` measures it).
# Force: no prior (the geometry says nothing of contact); the light is what senses the press.
name: fibercal
features: [flexor_mm, extensor_mm, direction, flexor_stretch_mm, extensor_stretch_mm]
targets: [theta_total_deg, theta_dip_deg, theta_pip_deg, theta_mcp_deg, force_n]
prior: kinematics_stretch
# Eight hidden units: as accurate as 15 here, ~3x cheaper per epoch, less prone to extrapolate.
hidden_units: 8
n_restarts: 2
epochs: 120
mu: 0.005
mu_max: 1.0e10
min_grad: 1.0e-7
# Every 3rd row of a fold: 30 Hz frames in a dwell repeat each other; keeps the budget of make all.
train_stride: 3
per_target:
  force_n:
    features: [flexor_mm, extensor_mm, intensity_ratio, direction, flexor_stretch_mm,
      extensor_stretch_mm]
    prior: none
