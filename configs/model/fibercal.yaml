# fibercal's default model: one trainbr network per target, on inputs the rig really measures.
# Beyond the seed's three: the loading direction (sheath friction makes loading and unloading
# differ) and both motors' present load (0.1 % of stall torque: a tendon-tension proxy that the
# XL430 reports in the same sync read as its position). On the calibrated twin these take the
# random-split total-angle RMSE from ~2.3 to ~0.8 deg vs labels (feature study in the README).
name: fibercal
features: [flexor_mm, extensor_mm, intensity_ratio, direction, flexor_load, extensor_load]
targets: [theta_total_deg, theta_dip_deg, theta_pip_deg, theta_mcp_deg, force_n]
# Eight hidden units: as accurate as 15 here, ~3x cheaper per epoch, less prone to extrapolate.
hidden_units: 8
n_restarts: 2
epochs: 120
mu: 0.005
mu_max: 1.0e10
min_grad: 1.0e-7
# Every 3rd row of a fold: 30 Hz frames in a dwell repeat each other; keeps the budget of make all.
train_stride: 3
per_target: {}
