# The thesis's MRAC simulation (ch. II 4.1, Table 3, Fig. 13): the reduced plant of eqs. 3-6,
# x' = a x + b (u - Theta) with a = -sigma0/sigma3, b = mu k/sigma3, Theta = -alpha/k, started
# from x(0) = 1 mm of slip. SI units (x and u in m), as the thesis's x(0) = 0.001. The plant's
# Table 3 numbers (sigma0, sigma3, k, mu) are rig numbers: configs/rig/common.yaml,
# gripper.table3. The same file runs slip compensation or no control with controller=slip/none.
# Seed figure: the slip rate reaches zero at around 3 s and x tracks the reference x_m.
name: grasp_table3
module: grasp.anti_slip
params:
  controller: mrac
  scenario: table3
  duration_s: 10.0
  dt_s: 0.001                 # fixed step; the plant is stepped exactly with u held
  table3:
    # F_n = k y + alpha (eq. 3): the thesis gives no alpha; 0.014 N assumed, so Theta = -1 mm,
    # an offset of the same size as the initial slip for the adaptation to find.
    alpha_n: 0.014
    x0_m: 0.001               # x(0) = 0.001: 1 mm of slip at the start (ch. II 4.1)
    u_limits_m: [-0.05, 0.05] # grip displacement clamp (assumed: wide, never reached here)
    slip_rate_tol_mm_s: 0.01  # "reaches zero": below 1 % of the initial 1 mm/s (assumed)
  reference:
    # a_m = a + b k_x(0) = -1.5 + 2.1 * (-0.7619) = -3.1 (eq. 11, nominal gains = initial ones);
    # b_m = b k_I(0) = 0: Table 3's k_I(0) cell is empty in the thesis, 0 assumed.
    a_m: -3.1
    b_m: 0.0
  slip:
    gain: 1.0                 # u -= dx: close the grip by the new slip (the thesis's compensation)
    deadband: 0.0             # noiseless simulation
  mrac:
    gamma: [10.5, 10.5, 10.5] # gamma_1,2,3 (Table 3)
    k_x0: -0.7619             # Table 3
    k_i0: 0.0                 # assumed (empty in the thesis's Table 3)
    theta0: 0.0               # assumed: no prior on Theta
    b_sign: 1                 # b = mu k / sigma3 > 0
    dead_zone: 0.0            # noiseless simulation
  watchdog:
    timeout_s: 0.1            # the exact measurement never goes stale; kept as on the rig
    max_invalid: 0
