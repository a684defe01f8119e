# The thesis's bottle experiment on the twin (ch. II 4.2, Figs. 16-17) under MRAC (eqs. 6-17):
# a 300 g bottle held between the tactile pad (one jaw) and the gripper's finger pad, pebbles
# poured in up to 500 g. The controller sees the pad's intensity and the jaws' distance, no
# force, and commands the jaw distance at rig.gripper.control_hz (6 Hz, as the seed). Seed
# figure: after the first impact the slip rate stays within +-0.2 mm/s.
# MRAC units here: x = pad slip deformation since the grasp, mm; u = jaw distance, mm.
name: grasp_mrac
module: grasp.anti_slip
params:
  controller: mrac
  scenario: bottle
  duration_s: 25.0
  dt_s: 0.001                 # physics step (LuGre pads, bottle, gripper, pad optics)
  mrac:
    gamma: [3.5, 3.5, 3.5]    # the thesis's 10.5 over the 3 N/mm stiffness: its force-unit tuning (assumed)
    k_x0: 0.0                 # no prior: the gains are learnt
    k_i0: 0.0
    # theta0 omitted: Theta_hat starts at the initial distance (bottle.initial_distance_mm)
    b_sign: 1                 # wider jaws, faster slip (Table 3's b > 0): all MRAC must know
    dead_zone: 0.002          # mm: about twice the averaged sensor noise (assumed)
  bottle:
    mass0_kg: 0.3             # Fig. 7: the bottle starts at 300 g
    mass_final_kg: 0.5        # ch. II 4.2: weight added up to 500 g
    pour_start_s: 2.0         # assumed (Fig. 7: steady until the pebbles hit the bottom)
    # The fill rate: 300 -> 500 g (Fig. 7, ch. II 4.2) over the ~20 s the thesis's runs last
    # (Fig. 15 compares them at 19 s; the uncontrolled bottle dropped at ~20 s): 10 g/s, taken
    # as steady (derived; the thesis prints no rate).
    pour_duration_s: 20.0
    impact_mass_kg: 0.01      # first pebbles hitting the empty bottom (assumed)
    impact_height_m: 0.15     # assumed
    impact_duration_s: 0.02   # assumed
    stream_ramp_s: 1.0        # the stream thins out over its last second (assumed)
    impact_settle_s: 1.0      # "after the first impact": from 1 s after it (assumed)
    # Jaw distance at which both pads touch the bottle (assumed: a 60 mm bottle and two 5 mm
    # pads), and the grasp before control. The thesis gives no grip force; its uncontrolled
    # bottle held until a critical weight near the full 500 g (it dropped at ~20 s, the end of
    # the pour), so the initial grip's static limit 2 mu_s F_n / g is set to 500 g (derived,
    # mu_s = Table 3's 1.5): F_n = 0.5 kg * 9.81 / (2 * 1.5) = 1.635 N, 0.545 mm past contact
    # at 3 N/mm.
    contact_distance_mm: 70.0
    initial_distance_mm: 69.455
  reference:
    # Eq. 7's reference model, for the MRAC and for scoring every controller's tracking.
    # b_m = a_m: with x_I = -x the reference relaxes towards the slip already measured,
    # x_m' = a_m (x_m - x), so e = x - x_m is the slip *rate* seen through a 1/|a_m| lag -- the
    # thesis's objective x' -> 0, not x -> 0, which no grip can undo (assumed design).
    a_m: -2.0
    b_m: -2.0
  # On a slip the phase classifier reports (rig.tactile.classifier), close the jaws this much
  # at the next control step (assumed: 0.2 mm, 0.6 N); none ignores it.
  slip_alarm_close_mm: 0.2
  # The classifier's slope window on the bottle: the pour creeps at ~0.005 /s, which a 0.1 s
  # window cannot tell from noise; 1 s can (~10 sigma). (assumed)
  classifier_window_s: 1.0
  watchdog:
    timeout_s: 0.1            # 20 board periods without a valid sample (assumed)
    max_invalid: 3
