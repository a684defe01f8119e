# The seed's bottle experiment on the twin (ch. II 4.2, Figs. 16-17) under MRAC (eqs. 6-17):
# a 300 g bottle held by two tactile pads, pebbles poured in up to 500 g. The controller sees
# the pad's intensity and the gripper's force reading and commands the jaws' normal force at
# rig.gripper.control_hz (6 Hz, as the seed). Seed figure: after the first impact the slip rate
# stays within +-0.2 mm/s.
# MRAC units here: x = pad slip deformation since the grasp, mm; u = normal force per jaw, N.
name: grasp_mrac
module: grasp
params:
  controller: mrac
  scenario: bottle
  duration_s: 25.0
  dt_s: 0.001                 # physics step (LuGre pads, bottle, gripper, pad optics)
  mrac:
    # b_m = a_m: with x_I = -x the reference relaxes towards the slip already measured,
    # x_m' = a_m (x_m - x), so e = x - x_m is the slip *rate* seen through a 1/|a_m| lag and the
    # gains adapt only while the bottle keeps slipping -- the seed's objective x' -> 0, not
    # x -> 0, which no grip can undo (assumed design; the seed gives no hardware gains).
    a_m: -2.0
    b_m: -2.0
    gamma: [10.5, 10.5, 10.5] # the seed's Table 3 rates, used here with x in mm and u in N
    k_x0: 0.0                 # no prior: the gains are learnt
    k_i0: 0.0
    # theta0 omitted: Theta_hat starts at the initial grip (bottle.initial_grip_n)
    b_sign: -1                # more grip, less slip: the only plant knowledge MRAC needs
    dead_zone: 0.002          # mm: about twice the averaged sensor noise (assumed)
  bottle:
    mass0_kg: 0.3             # Fig. 7: the bottle starts at 300 g
    mass_final_kg: 0.5        # ch. II 4.2: weight added up to 500 g
    pour_start_s: 2.0         # assumed
    pour_duration_s: 20.0     # assumed: the seed's uncontrolled bottle dropped after ~20 s
    impact_mass_kg: 0.01      # first pebbles hitting the empty bottom (assumed)
    impact_height_m: 0.15     # assumed
    impact_duration_s: 0.02   # assumed
    stream_ramp_s: 1.0        # the stream thins out over its last second (assumed)
    impact_settle_s: 1.0      # "after the first impact": from 1 s after it (assumed)
    initial_grip_n: 1.5       # holds 459 g at mu_static 1.5 (assumed)
  watchdog:
    timeout_s: 0.1            # 20 board periods without a valid sample (assumed)
    max_invalid: 3
