# The prototype finger and its rig: every number that describes it lives here, once.
# Sources are the thesis (the dissertation, chapters IV-VI) unless marked "assumed".
# Selected through rig/twin.yaml, rig/hardware.yaml or rig/playback.yaml, which include this file.
name: prototype
kind: twin
seed: 0

finger:
  # Total length 165 mm (ch. V 4.1); the split between phalanges is assumed (human index proportions).
  link_lengths_mm: {metacarpal: 60.0, proximal: 48.0, middle: 30.0, distal: 27.0}
  # Mechanical maximum range of motion DIP/PIP/MCP 80/65/90 deg (ch. V 4.1).
  hard_stops_deg: {dip: [0.0, 80.0], pip: [0.0, 65.0], mcp: [0.0, 90.0]}
  # Operating ranges used by the protocols: the bending simulation's maxima DIP/PIP/MCP 70/70/80 deg
  # (ch. VI 2.1, Fig. 50), PIP held at its 65 deg stop.
  operating_deg: {dip: [0.0, 70.0], pip: [0.0, 65.0], mcp: [0.0, 80.0]}
  # Table 6 (row i = joint i): flexor triangle sides a, b, rest angle phi; extensor arc radius r.
  tendon:
    a_mm: {dip: 5.80, pip: 6.62, mcp: 9.44}
    b_mm: {dip: 5.68, pip: 6.70, mcp: 9.17}
    phi_deg: {dip: 107.71, pip: 97.83, mcp: 100.55}
    r_mm: {dip: 3.40, pip: 4.20, mcp: 6.90}
  # Share of a commanded total angle each joint takes (they sum to 1). The thesis gives no split:
  # it fixes the pre-tension "to produce the uniform joint angle motion" (ch. V 2.2). assumed:
  # near-uniform, the MCP a little more, as the twin's hood springs settle a commanded 120 deg
  # at 1.25 N (twin.finger.joint_stiffness_nmm_per_rad); not the extensor moment arms'
  # proportions (0.23/0.29/0.48 from Table 6's r), which the springs do not follow.
  coupling: {dip: 0.30, pip: 0.33, mcp: 0.37}
  # Calibration sweep of the total angle (ch. V 5: 0 -> 120 deg).
  total_angle_deg: [0.0, 120.0]
  # 1 N of tendon force elongates the fibre about 0.35 mm (ch. V 3): the linear figure the
  # estimator's stretch feature uses (rig.features); the twin's tendons follow fibre's E(F).
  tendon_compliance_mm_per_n: 0.35
  # Initial tendon force 1-1.5 N, different per session (ch. V 5).
  pretension_n: [1.0, 1.5]
  # Force at the fingertip: "Maximum loading force measured in this study is 3 N on the tactile
  # tip" (abstract); the contact-force controllers' targets stay inside it.
  tip_force_n: [0.0, 3.0]
  # Rigid-body dynamics (ch. IV, appendix A; rig.dynamics) and the weight in the
  # twin's statics (rig.twin.finger): one set for both. The finger weighs 28 g in total
  # (ch. V 4.1); the split is assumed in proportion to the link lengths.
  link_masses_g: {metacarpal: 10.2, proximal: 8.1, middle: 5.1, distal: 4.6}
  # Each link is a uniform solid cylinder of this radius (assumed: the printed bones are ~16 mm wide).
  link_radius_mm: 8.0
  # The thesis's 4-joint chain has a base joint theta1 in [-10, 10] deg (Fig. 26) that spreads the
  # workspace out of the flexion plane (Figs. 26-28): read as abduction about the palm normal.
  # The prototype has no such joint (fixed at 0); it exists in the dynamics only.
  abduction_deg: [-10.0, 10.0]
  # No tendon drives abduction on the prototype: its torque limit uses the MCP arm (assumed).
  abduction_moment_arm_mm: 6.90
  # Gravity in the base frame (x along the straight finger, flexion towards -z): the finger
  # horizontal, palm down, so flexing moves the tip down, as the twin's camera sees it
  # (twin.camera.base_px). assumed: the thesis shows no bench orientation.
  gravity_m_s2: [0.0, 0.0, -9.81]
  # The fibre as a tendon (rig.fibre): clear TPU 1.8 mm in diameter (ch. V 3); its tensile test
  # gives a modulus falling from 168.52 to 109.90 MPa over 0-5 N (ch. V 3), read as a secant
  # modulus linear in the tension (assumed shape between the two figures; past 5 N its tangent
  # stiffness carries on);
  # Poisson's ratio of polyurethane ~0.4 (ch. VI 2.2, eq. 35). The length is assumed: the
  # thesis gives none; 150 mm from motor to tip (the finger is 165 mm, ch. V 4.1) makes the
  # low-force compliance L / (E A) = 0.35 mm/N, the thesis's measured figure (ch. V 3).
  fibre:
    diameter_mm: 1.8
    length_mm: 150.0
    young_modulus_mpa: [168.52, 109.90]
    modulus_force_n: [0.0, 5.0]
    poisson_ratio: 0.4

motor:
  model: XL430-W250
  ticks_per_rev: 4096          # XL430 encoder resolution (e-manual)
  pulley_radius_mm: 8.0        # r_m = 8 mm (ch. V 2.1)
  flexor_id: 1                 # bus IDs: a setting of the bench (assumed)
  extensor_id: 2               # (assumed, as flexor_id)
  # Travel relative to the rest pose (assumed margins): 0-120 deg total needs 11.66 mm of flexor
  # and 10.39 mm of extensor (eqs. 30-31 at finger.coupling; tests/rig/test_kinematics.py).
  safe_travel_mm: [-2.0, 14.0]
  max_tendon_force_n: 5.0      # tendon force stays under 5 N (ch. VI 2)
  # XL430-W250 stall torque 1.4 N m at 11.1 V (datasheet); present load counts 0.1 % of it, so
  # one unit is 1.4 N mm / 8 mm = 0.175 N of tendon tension.
  stall_torque_nmm: 1400.0
  profile_velocity: 50         # x 0.229 rev/min = 11.5 rev/min, about 9.6 mm/s of tendon on the pulley
  rate_hz: 50.0                # motor-state polling of the capture loop (assumed: the thesis gives none)
  clock_wrap_ms: 32768         # Realtime Tick counts 0-32767 ms and wraps (XL430 e-manual)
  # A measured travel may pass safe_travel_mm by this much before a table is refused: the
  # goals are clamped to it, the tracking error and back-driving are not (assumed).
  travel_margin_mm: 0.5

camera:
  # Azure Kinect colour stream (ch. V 4; the thesis gives no mode): 1280x720 at 30 fps, MJPG
  # (assumed: a mode the Kinect offers, the markers a few pixels wide at 400 mm).
  width: 1280
  height: 720
  fps: 30.0
  color_format: MJPG
  # Typical Azure Kinect colour intrinsics at 720p (assumed; a real unit reports its own).
  fx: 605.0
  fy: 605.0
  cx: 640.0
  cy: 360.0
  distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
  distance_mm: 400.0           # camera to finger plane (assumed bench layout)
  jpeg_quality: 90             # the twin's MJPG encoder (assumed)
  # Exposure to host receive of a colour frame (Kinect pipeline: readout, MJPG, USB; assumed ~one
  # frame). A constant the clock fit cannot see: align subtracts it to put exposures on the host clock.
  exposure_to_host_ms: 35.0
  clock_wrap_us: 0             # Kinect device timestamps are 64-bit us: they never wrap (0 = none)
  # A camera label's total is the sum of its three joint angles (extract writes it so); a total
  # further than this from DIP + PIP + MCP is refused (assumed: rounding to 0.01 deg per angle).
  label_sum_tolerance_deg: 0.05

board:
  # Arduino Uno: moving average at about 200 Hz (ch. II 4.2), the photodiode's 0-5 V (ch. V 3)
  # on the Uno's 10-bit ADC (ATmega328P datasheet).
  rate_hz: 200.0
  adc_bits: 10
  vref_v: 5.0
  moving_average_n: 4          # samples averaged (assumed: the thesis names the method, not the window)
  load_cell_capacity_n: 49.0   # HT Sensor 5 kg load cell (ch. V 4.1)
  # The tendon's own HT Sensor 5 kg load cell (ch. V 4.1: "a loadcell ... to measure the tendon
  # forces"), on the board's third HX711; optional on the bench, recorded when fitted.
  tendon_load_cell: true
  firmware_version: "2.0.0"    # FW_VERSION of rig/firmware/fibercal_board (PROTOCOL.md §1)
  clock_wrap_us: 4294967296    # micros() is a uint32 (Arduino manual; rig/firmware/PROTOCOL.md)

markers:
  # Coloured stickers on the links as the camera sees them (BGR 0-255) and their size (assumed).
  base: {bgr: [40, 40, 200], radius_mm: 4.0}
  mcp: {bgr: [40, 190, 40], radius_mm: 4.0}
  pip: {bgr: [200, 90, 30], radius_mm: 3.5}
  dip: {bgr: [30, 200, 230], radius_mm: 3.5}
  tip: {bgr: [200, 40, 200], radius_mm: 3.0}

stage:
  # The stage presses the surface 0-4 mm into the fingertip (ch. VI 3.1).
  travel_mm: [0.0, 4.0]
  # XL430-W250 no-load speed 57 rev/min at 12 V (datasheet) on the 8 mm lead: 7.6 mm/s.
  max_speed_mm_s: 7.5
  rate_hz: 50.0                # stage-state polling (assumed)
  # Driven by a third XL430 on the tendon motors' bus (ch. VI 3: "three motors (Dynamixel
  # XL430) for driving the manipulator and linear stage"), in position mode on a lead screw.
  motor_id: 3
  # assumed: a common T8 lead screw with 8 mm lead (2 um per encoder tick), so the stage
  # crosses the fingertip's postures in seconds (calibration by touch)
  lead_screw_pitch_mm: 8.0
  clock_wrap_ms: 32768         # the stage XL430's Realtime Tick wraps at 32767 ms (e-manual)
  # The same axis as a ruler (calibration by touch, rig/touch.py): a flat pad, its face normal
  # to the axis, advances along axis_deg; position 0 is origin_mm in the rig's frame (the
  # finger's nominal base). The press direction of ch. VI 3.1 (twin.contact.force_direction_deg).
  touch:
    axis_deg: 160.0
    # assumed: at position 0 the pad's face is 15 mm short of the straight finger's tip (the
    # tip comes 5 mm nearer at 25 deg total before it flexes away)
    origin_mm: [160.2, -58.3]
    # assumed: 60 mm of lead screw reaches the tip from straight to 100 deg total
    travel_mm: [0.0, 60.0]
    # assumed: the silicone fingertip is as wide as the printed bones (finger.link_radius_mm)
    tip_radius_mm: 8.0
    # Contact: 0.06 N is 4 sigma of one axis of the fingertip cells (twin.contact's 0.015 N),
    # on 2 consecutive rows; the approach stops at 0.3 N and retracts, so the tip carries at
    # most 0.5 N with the reaction time (assumed).
    contact_force_n: 0.06
    contact_samples: 2
    stop_force_n: 0.3
    # assumed: 5 mm/s from 3 mm short of the nominal contact (at 0.05-0.7 N/mm of finger and
    # pad in series the load rises under 3.5 N/s, so a 20 ms reaction adds < 0.1 N)
    approach_speed_mm_s: 5.0
    approach_margin_mm: 3.0
    # assumed: re-mounting the base by hand moves it ~0.5 mm and pitches it ~0.5 deg
    mount_offset_sd_mm: 0.5
    mount_pitch_sd_deg: 0.5

tactile:
  # The soft optical tactile pad of chapters I-II (Dragon Skin 10 ridge with a TPU lightguide).
  # The thesis's figures give no dimensions: height and length are assumed (finger-sized pad).
  pad_height_mm: 15.0          # l in eq. 1, z = (l/theta)(1 - cos theta) (assumed)
  pad_length_mm: 20.0          # contact length; slipping further drops the object (assumed)
  # Tilt fit f(theta) = p1 theta + p2, theta in deg, RMSE 0.007148 over 0-10 deg (ch. II 2.2).
  tilt_slope_per_deg: -0.03871
  tilt_offset: 1.002
  tilt_fit_deg: [0.0, 10.0]
  tilt_fit_rmse: 0.007148
  # The fit is extrapolated to 20 deg before a reading counts as invalid (assumed; it reaches
  # zero intensity at 25.9 deg).
  max_valid_tilt_deg: 20.0
  # The optics behind the fit (ch. I 2-3): the ridge's tilt theta (eq. 1) opens the gap between
  # the two fibre faces and shifts them sideways; light crosses the gap as
  #   T = g(delta0 + r_gap |theta|) / g(delta0) * overlap(r_shift |theta|),
  # g(delta) = 1 / (1 + (delta / gap_scale)^2) the transmittance against the gap (Fig. 3e) and
  # overlap(s) the shared area of two fibre cores offset by s. The thesis prints no Fig. 3e values.
  optics:
    fibre_diameter_mm: 1.75    # the TPU lightguide (ch. I 3)
    initial_gap_mm: 2.0        # assumed: the thesis keeps it below 4 mm, on the flat part of Fig. 3e
    # assumed: g(4 mm) = 0.9, so the curve is flat (within 10 %) below the thesis's 4 mm
    gap_scale_mm: 12.0
    # Fig. 2e: 5 mm lateral motion (a 0.69 rad tilt of the 15 mm ridge, eq. 1) opens ~2.2 mm.
    gap_opening_mm_per_rad: 3.19
    # Sideways shift of the faces per radian: assumed, set so the twin's tilt sweep gives the
    # thesis's slope -0.03871 / deg (the calibration job reproduces it, tests check).
    face_shift_mm_per_rad: 3.006
  # Viscoelastic hysteresis of silicone and TPU (ch. I 3, Fig. 5d-e at 0.5 Hz): a share of the
  # light loss follows the load through a first-order creep (assumed share and time constant;
  # loops open at 0.5 Hz yet stay linear and reproducible, as the thesis's).
  hysteresis_fraction: 0.08
  hysteresis_tau_s: 0.3
  # The pad's silicone (ch. I 3). Intensity falls linearly with normal force over 1-5 N for both
  # (Fig. 5b-c); Dragon Skin 10 is the more sensitive with the wider range and is the one used
  # after ch. I (the thesis prints no slopes: 4 %/N assumed, a 20 % drop at 5 N, the scale of
  # Fig. 5b; Mold Star 20T half of it, assumed). Lateral and normal stiffness of the
  # ridge: assumed, Mold Star 20T (Shore 20A) twice Dragon Skin 10 (Shore 10A); the normal one
  # as E A / l of a ~0.15 MPa silicone over ~100 mm^2 of a 15 mm ridge (Dragon Skin 10: 1 N/mm).
  material: dragon_skin_10
  materials:
    dragon_skin_10:
      {force_slope_per_n: 0.04, lateral_stiffness_n_per_mm: 1.0, normal_stiffness_n_per_mm: 1.0}
    mold_star_20t:
      {force_slope_per_n: 0.02, lateral_stiffness_n_per_mm: 2.0, normal_stiffness_n_per_mm: 2.0}
  force_linear_n: [1.0, 5.0]
  # Damping of the ridge's lateral motion: its spring-back after a slip takes
  # damping / stiffness ~ 50 ms on Dragon Skin 10 (assumed).
  lateral_damping_n_s_per_mm: 0.05
  # Stick / pre-slip / slip from the intensity stream alone (ch. I 3: no force input), on the
  # slope of the board samples over slope_window_s. Stick: steady, or falling at least
  # pre_slip_fraction of the steepest fall since the last slip (the stick rate); pre-slip:
  # falling slower than that (the thesis's "slowly decreases before the object actually slips");
  # slip: rising faster than slip_rise_fraction of the stick rate (the ridge springs back and
  # the light is restored) until the rise drops below slip_exit_fraction of that threshold.
  # Below floor_per_s a slope is noise (~4 sigma of the estimate). (assumed values)
  classifier:
    slope_window_s: 0.1
    pre_slip_fraction: 0.6
    slip_rise_fraction: 0.5
    slip_exit_fraction: 0.3
    floor_per_s: 0.06
  # The named baseline: slip when |dI/dt| over the same window passes a fixed threshold, set
  # above the stick rate of the test (0.3 /s at 1 mm/s) so stick alone does not trip it.
  # (assumed)
  baseline_threshold_per_s: 0.4
  bandwidth_hz: 3.0            # responds up to 3 Hz (ch. I 3, Fig. 5f)
  rate_hz: 200.0               # moving-averaged at about 200 Hz by the board (ch. II 4.2)
  noise_std: 0.002             # assumed: below the fit RMSE 0.007, which includes misfit
  # Readings the loop refuses (assumed): dark below 5 % of I0 (the fit reaches it only past
  # 24 deg); saturated at the ADC's full scale, I0 set at ~77 % of it.
  dark_ratio: 0.05
  saturation_ratio: 1.3
  # The board's analog full scale (the thesis's photodiode boards read 0-5 V, ch. V 3; its
  # tactile board, an Adafruit Metro, is taken as the 5 V one: assumed). With I0 at 1/1.3 of
  # it the untouched pad reads 3.85 V: the volts Fig. 8's 0.1 V and 0.05 V are read in.
  full_scale_v: 5.0
  contact:
    # LuGre pad/object contact (eq. 2). The thesis's Table 3 values (gripper.table3: sigma0 15 N/m,
    # sigma3 10 N s/m) are for its normalised simulation (at 15 N/m a 300 g bottle would bend
    # the bristle 0.2 m); for a 300-500 g bottle on the real pad these are assumed:
    # sigma0 makes the 500 g bottle tilt the pad ~6 deg (inside the 0-10 deg fit), sigma1 damps
    # the object on the pads at ~0.4 of critical, mu_static is Table 3's mu = 1.5 (tacky
    # silicone), mu_coulomb and the Stribeck velocity are assumed.
    sigma0_n_per_m: 3000.0
    sigma1_n_s_per_m: 20.0
    sigma2_n_s_per_m: 2.0
    mu_static: 1.5
    mu_coulomb: 1.2
    stribeck_velocity_mm_s: 2.0

gripper:
  # Two-finger gripper (ch. II 4.2: Robotiq 2F-85) with the tactile pad on ONE jaw; the other jaw
  # is the gripper's own finger pad. The thesis commanded the jaw distance, not a force, and read
  # no force in the loop.
  model: Robotiq 2F-85
  stroke_mm: [0.0, 85.0]       # 2F-85: 85 mm stroke (its name; Robotiq 2F-85 manual)
  speed_mm_s: 20.0             # jaw speed the twin and the driver use (assumed: the 2F-85's slowest)
  # The 2F-85's registers (Robotiq 2F-85 manual, Modbus RTU): position request 0-255 from open
  # to closed, taken as linear over the stroke (assumed: 0.33 mm a count; a real gripper is
  # calibrated by reading gPO at both ends); speed 0-255 over 20-150 mm/s; force 0-255, the
  # lowest setting here (assumed: the squeeze comes from the distance, 1-5 N, far below it).
  position_counts_open_closed: [0, 255]
  speed_range_mm_s: [20.0, 150.0]
  force_count: 0
  # Squeeze window the grasp controllers are clamped to, as the nominal normal force it gives
  # (distance = contact - force / stiffness): a grasp is never opened by the controller, and the
  # pad's force response is linear only up to 5 N (ch. I 3). (assumed limits)
  force_limits_n: [0.5, 5.0]
  # Series normal stiffness of the squeeze: sensor pad + finger pad + object (assumed: Dragon Skin
  # 10 (~0.15 MPa) over a ~15 x 20 mm pad 15 mm thick gives ~3 N/mm).
  pad_normal_stiffness_n_per_mm: 3.0
  control_hz: 6.0              # the thesis commanded the gripper distance at 6 Hz (ch. II 4.2)
  # LuGre contact of the gripper's own finger pad (the jaw without the sensor). assumed: a
  # silicone pad like the sensor's (the 2F-85 ships with soft fingertip pads).
  finger_contact:
    sigma0_n_per_m: 3000.0
    sigma1_n_s_per_m: 20.0
    sigma2_n_s_per_m: 2.0
    mu_static: 1.5
    mu_coulomb: 1.2
    stribeck_velocity_mm_s: 2.0
  # The thesis's reduced gripper-sensor model for its simulation (ch. II 4.1, Table 3; eqs. 3-5).
  table3:
    sigma0_n_per_m: 15.0       # Table 3 (LuGre contact stiffness)
    sigma3_n_s_per_m: 10.0     # Table 3 (sigma3 = sigma1 + sigma2, eq. 4)
    k_n_per_m: 14.0            # Table 3 (gripper spring, F_n = k y + alpha, eq. 3)
    mu: 1.5                    # Table 3
