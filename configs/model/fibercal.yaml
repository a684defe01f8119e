# fibercal's default model: one trainbr network per target, on inputs the rig really measures.
#
# Angles: the network learns the correction to the nominal tendon kinematics (prior:
# kinematics, rig.features.KinematicPrior), from the tendon travels, the loading direction
# (sheath friction makes loading and unloading differ) and both motors' present load (0.1 % of
# stall torque: a tendon-tension proxy the XL430 reports in the same read as its position).
# Where it has no data it falls back to the geometry instead of extrapolating a tanh, which is
# what carries it to an unseen session. The intensity ratio is left out of the angle models:
# on the calibrated twin the fibre is re-seated each session (bend loss differs by ~15 %), and
# with it the unseen-session RMSE rises from 3.6 to 4.8 deg (README, "Results").
# Force: no prior (the geometry says nothing of contact); the light is what senses the press.
name: fibercal
features: [flexor_mm, extensor_mm, direction, flexor_load, extensor_load]
targets: [theta_total_deg, theta_dip_deg, theta_pip_deg, theta_mcp_deg, force_n]
prior: kinematics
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
    features: [flexor_mm, extensor_mm, intensity_ratio, direction, flexor_load, extensor_load]
    prior: none
