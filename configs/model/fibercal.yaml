# fibercal's default model: trainbr networks (one per target) on inputs the rig really measures.
# Placeholder until the calibration study picks the features (see README, "Train").
name: fibercal
features: [flexor_mm, extensor_mm, intensity_ratio, direction]
targets: [theta_total_deg, theta_dip_deg, theta_pip_deg, theta_mcp_deg, force_n]
hidden_units: 15
n_restarts: 2
epochs: 300
mu: 0.005
mu_max: 1.0e10
min_grad: 1.0e-7
train_stride: 1
per_target: {}
