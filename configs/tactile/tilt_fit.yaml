# The tactile pad's tilt fit on the twin (ch. II 2.2, Fig. 10): "sensor data points are
# collected by tilting the sensor to one side", 0-10 deg, and a line f(theta) = p1 theta + p2 is
# fitted (the thesis: p1 = -0.03871 / deg, p2 = 1.002, RMSE 0.007148).
# `python -m pipeline.tactile.tilt_fit` (make tactile-tilt-fit) records this sweep on the twin
# pad, fits the line and exports it to models/tactile_tilt/v<N>/.
tilt_range_deg: [0.0, 10.0]   # ch. II 2.2
# The hand tilts the pad up to 10 deg and back (assumed: a 10 s sweep, 3 times, no press).
sweep_period_s: 10.0
cycles: 3
normal_force_n: 0.0
# Tilt read off a protractor while the hand holds the pad (assumed 1 sigma, deg); the thesis's
# RMSE includes such reading error besides the pad's lag, creep and noise.
angle_error_deg: 0.12
# Every n-th board sample is a data point (200 Hz / 20 = 10 points a second, assumed).
sample_every: 20
