# The thesis's recipe (ch. V 4.2): trainbr, 15 hidden neurons, the three inputs, total angle out.
name: thesis
features: [flexor_mm, extensor_mm, intensity_ratio]
targets: [theta_total_deg]
hidden_units: 15
n_restarts: 1
epochs: 1000
mu: 0.005
mu_max: 1.0e10
min_grad: 1.0e-7
