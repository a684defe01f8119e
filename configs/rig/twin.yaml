# The digital twin of the rig: the embedded default. Twin-only parameters go under `twin:`.
# Geometry, ranges and device settings come from common.yaml; what follows exists only in the twin.
# "assumed" marks a value the thesis does not give, with the reason for the choice. Every effect
# has an `enabled` switch (e.g. rig.twin.optics.enabled=false) so it can be isolated.
defaults:
  - common
  - _self_

name: twin
kind: twin
seed: 0
twin:
  finger:
    # Return springs of the flexible-resin hoods (Formlabs Flexible 50A, ch. V 4.1; the thesis
    # gives no stiffness). assumed: refitted with the links' weight on (9.2 N mm on the straight
    # MCP), so the equilibrium spreads commanded totals as finger.coupling does (the thesis
    # expects a uniform motion, ch. V 4.2): 4.6 deg rms on the nominal finger at 1.25 N, where
    # the weightless twin's 10 / 11.3 / 13.8 left 10.0 under the weight (the DIP at 2 deg of a
    # 60 deg total). Stiffer follows the spread better but pulls the flexor further past the 5 N
    # of ch. VI 2 through the sheath friction; at these, 10 of 24 sessions pass it in a 0-120 deg
    # sweep, 6 on the weightless twin (make study-hood-springs; docs/design.md). N mm / rad.
    joint_stiffness_nmm_per_rad: {dip: 12.0, pip: 14.5, mcp: 23.0}
    # Per-session spread (tuned to the thesis's unseen-session RMSE,
    # pipeline/twin_report/tuning.py; re-assembly and resin ageing of the hoods, part of the
    # session-to-session variation behind the thesis's 5.69 deg unseen session).
    stiffness_jitter_frac: 0.30
    # Per-session spread of the Table 6 moment arms (tuned as above; fibre
    # seating in the sheaths changes the effective arms; with 0.02 the thesis recipe reached only
    # 0.96 deg on an unseen session against the thesis's 5.69; past 0.3 a session's travels
    # leave the others' range and the recipe's unseen figure runs away, 9-21 deg).
    geometry_jitter_frac: 0.25
    newton_iterations: 4          # warm-started; converges to < 1e-6 deg in 3-4 (assumed)
    # The links' weight loads the joints (finger.link_masses_g under finger.gravity_m_s2, the
    # same masses and orientation as the chain dynamics): about 9.2 N mm on the MCP straight.
    gravity_enabled: true

  friction:
    enabled: true
    # Capstan exponent mu * wrap (assumed: TPU in resin sheaths mu ~0.25 over ~0.6 rad of wrap);
    # the thesis notes friction must be compensated on top of elongation (ch. V 3).
    # Tuned (pipeline/twin_report/tuning.py): the hysteresis it gives is what keeps the
    # thesis recipe at ~1 deg within one session (the thesis: 1.17); at 0.15 it reached 0.67,
    # at 0.75 / 0.65 under the stiffer springs of the weighted finger 0.85, at 0.9 / 0.8 0.97
    # on rows with the label-error model but 0.62 on make all's rendered sessions.
    flexor_mu_wrap: 1.1
    extensor_mu_wrap: 1.0
    jitter_frac: 0.5              # per session (tuned 0.2 -> 0.5: sheath wear and seating)
    # stick: inside the capstan band exp(-mu wrap) .. exp(mu wrap) the tendon sticks in its
    # sheath and the joint side keeps its tension (Euler-Eytelwein; rig.twin.finger.SheathFriction);
    # dahl: the ratio turns with the travel over slip_mm, which raises the joint-side tension as
    # the motor releases (the twin before the band; kept for comparison).
    model: stick
    # dahl only: travel to reverse the friction direction (assumed: sheath compliance; tuned
    # 0.3 -> 0.5 with the friction above, a wider loop).
    slip_mm: 0.5

  motors:
    rest_ticks: 2048              # assumed: XL430 mid-turn at power-up; rest pose = position read at start
    rest_jitter_ticks: 300        # assumed: the horn is re-mounted by hand per session
    noise_enabled: true
    position_noise_ticks: 1       # present position jitters by +-1 tick (assumed: the XL430 encoder's LSB)
    velocity_unit_rpm: 0.229      # XL430 e-manual: profile velocity unit 0.229 rev/min
    # Present Load (XL430 e-manual: 0.1 % of max torque, estimated from the motor current, not a
    # torque sensor). The thesis gives no figures; all assumed: gear friction a band of +-2 units
    # (0.35 N of tendon) plus 10 % of the load, a current-sense zero of +-3 units per session and
    # motor, 1.5 units of read noise. 1 unit = 0.175 N of tendon on the 8 mm pulley.
    present_load:
      enabled: true
      deadband_units: 2.0
      deadband_load_fraction: 0.10
      offset_units: 3.0
      noise_units: 1.5

  optics:
    enabled: true
    bend_enabled: true
    # Arc length l_A over which the fibre bends at each joint, eq. 34 r = 180 l_A / (pi theta)
    # (assumed: about the hood length of each joint, larger for the larger joint).
    bend_arc_mm: {dip: 7.0, pip: 8.0, mcp: 11.0}
    # Bend loss grows as the radius falls (ch. VI 2.1); law and values assumed, tuned so a 0-120 deg
    # sweep loses 10-40 % in total with stretch included (ch. V Figure 43, ch. VI 4).
    bend_ref_radius_mm: 10.0
    bend_loss_at_ref: 0.12
    bend_exponent: 1.5
    stretch_enabled: true
    # Stretch loss follows the fibre's narrowing, the transverse strain nu * strain (eq. 35, nu
    # finger.fibre.poisson_ratio), the strain over both tendons from E(F) (rig.fibre). Figure 52:
    # a 30 mm sample stretched 2 mm loses ~30 %, < 1 mm < 15 % (ch. VI 2.2); the exponent is
    # assumed, > 1 so 1 mm gives 13 %. On the 150 mm tendons the same loss needs five times the
    # elongation: 5 N stretches them 2.7 mm, a 6 % loss.
    stretch_ref_sample_mm: 30.0
    stretch_ref_elongation_mm: 2.0
    stretch_loss_at_ref: 0.30
    stretch_exponent: 1.2
    pinch_enabled: true
    # Pinch at the tip: roughly linear attenuation with force, the hard surface clearly steeper
    # (ch. VI 3.1, Figure 59: "less force-dissipating buffer"). Hard: ch. VI 2.3's pinch, 0.1 N
    # pinches the fibre 0.01 mm (Figure 55) and a 0.1 mm radius change loses about 10 % of the
    # light, so 0.10 per N. Soft: the thesis prints no slope; assumed 0.075 per N, a quarter of
    # the force spent in the silicone's buffer, so the hard surface at MCP 0 stays steeper than
    # the soft one at MCP 30 deg (the posture gain below, Figures 59-61).
    pinch_loss_per_n: {soft: 0.075, hard: 0.10}
    # The slope depends on posture (Figures 60-61, MCP 0/10/30 deg); assumed +0.5 % per deg of MCP.
    pinch_posture_gain_per_deg: 0.005
    viscoelastic_enabled: true
    # Soft-material viscoelasticity makes loading and unloading differ (ch. VI 3.1, Figure 63 at
    # 0.04-0.2 Hz); standard-linear-solid share and time constant assumed (loops open at 0.1 Hz).
    viscoelastic_fraction: 0.3
    viscoelastic_tau_s: 2.0
    # Per-session spread of the bend loss (tuned as above; the fibre is re-seated
    # at each assembly, so the light-angle relation is not the same from session to session;
    # with the stretch loss on the strain, tiny on the 150 mm tendons, the bend loss is nearly
    # all the light's session dependence: 0.15 left the unseen session at 3.4 deg).
    bend_jitter_frac: 0.35
    led:
      # Photodiode volts through a lossless fibre (assumed: puts the rest level I0 at ~3.8-4.4 V of 0-5 V).
      full_scale_v: 4.5
      coupling: [0.85, 1.0]       # per session: LED-to-fibre seating (assumed)
      drift_enabled: true
      # assumed: LED output after warm-up drifts a few 0.1 % over minutes (thermal); ~0.4 % rms.
      drift_per_sqrt_s: 0.0005
      drift_tau_s: 300.0
      noise_enabled: true
      amplifier_noise_v: 0.006    # assumed: ~1 ADC count of amplifier noise before the moving average

  contact:
    enabled: true
    # Surface against the silicone fingertip pad. The thesis's largest tip force is 3 N (abstract:
    # "maximum loading force measured in this study is 3 N on the tactile tip") over the 0-4 mm
    # press (ch. VI 3.1): hard 0.70 N/mm gives 3.0 N at 4 mm; the soft surface adds a little
    # compliance in series with the fingertip's own silicone, 2.9 N (assumed).
    stiffness_n_per_mm: {soft: 0.68, hard: 0.70}
    force_exponent: 1.05          # assumed: slight stiffening of the pad
    force_direction_deg: 160.0    # assumed: the stage pushes the pad mostly back along the finger
    # The thesis observes the press does not change the finger's motion (ch. VI 3.1), so the tip
    # load goes into the structure by default and the pad's compression is the stage position.
    # On, J_tip^T F loads the joints and the finger yields: the pad's compression is the stage
    # travel minus the tip's deflection along the press direction, the pad law and the statics
    # solved together (rig/twin/contact.py). The finger's own tip stiffness through the joint
    # springs and elastic tendons (about 0.05-0.1 N/mm at MCP 10-30 deg, stiff against the stops
    # at MCP 0) is then in series with the pad: at 4 mm up to 3 N at MCP 0 (the pad alone once
    # every joint is on its stop) and 0.3-0.4 N flexed, the joints moving 10-20 deg (within the
    # thesis's 3 N at most; tests/rig/twin/test_press.py).
    torque_enabled: false
    # Newton steps per physics step of that joint solve (assumed: numerical; warm-started, it
    # stops early once converged; from the unloaded pose a press of 2 mm takes ~30, the
    # Gauss-Newton step leaving out the pad force's curvature term).
    press_newton_iterations: 40
    noise_enabled: true
    load_cell_noise_n: 0.015      # assumed: HX711 + 5 kg cell, ~0.01-0.02 N
    tendon_load_cell_noise_n: 0.015  # assumed: the same HT 5 kg cell and HX711 on the tendon

  camera:
    base_px: [420.0, 250.0]       # assumed bench layout: finger points right, flexes down, all in frame
    background_bgr: [150, 155, 160]  # assumed: a grey bench
    vignette_gain: -0.25          # assumed: darker corners from the bench lamp
    vertical_gain: -0.08          # assumed: the lamp above the bench, darker towards the bottom
    link_bgr: [110, 110, 110]     # assumed: Grey Resin links (ch. V 4.1)
    link_width_mm: 5.0            # assumed: printed link width as seen from the side
    noise_enabled: true
    noise_sigma: 2.0              # assumed: Kinect colour sensor noise, grey levels
    noise_bank_size: 8            # numerical (assumed): pre-rendered noisy backgrounds; temporal noise repeats
    blur_probability: 0.02        # assumed: occasional motion blur
    blur_length_px: 7             # assumed: a few pixels of motion
    occlusion_probability: 0.01   # assumed: cable / hand in front of a marker, or glare
    exit_probability: 0.005       # assumed: the camera is bumped and the tip leaves the frame
    # The Azure Kinect's MJPG is YCbCr 4:2:2 (Microsoft, Azure-Kinect-Sensor-SDK issue #1279):
    # chroma at full vertical resolution. 4:2:0 halves it and biases the static markers' labels.
    chroma_subsampling: "4:2:2"
    # Frames dropped or delivered late (all assumed; off by default so the default sessions,
    # and make all's figures, are those of a camera that delivers every frame on time). A
    # Kinect on a shared USB 3 controller drops a frame now and then and delivers some late:
    # a few percent of frames and a few frame periods are the order reported by users of the
    # Azure Kinect; tests switch them on.
    drop_probability: 0.0
    late_probability: 0.0
    late_ms: [20.0, 120.0]        # assumed: one to four frame periods at 30 fps

  clocks:
    enabled: true
    # Arduino Uno ceramic resonator: thousands of ppm (docs/design.md §2; assumed draw 2000-5000 ppm).
    board_drift_ppm: [2000.0, 5000.0]
    board_offset_us: [1000000.0, 60000000.0]     # board micros() since its reset (assumed 1-60 s)
    motor_drift_ppm: [0.0, 50.0]        # Dynamixel crystal (assumed)
    motor_offset_ms: [0.0, 32767.0]     # assumed uniform: the Realtime Tick wraps at 32767 ms (e-manual)
    camera_drift_ppm: [0.0, 20.0]       # Kinect device clock (assumed)
    camera_offset_us: [0.0, 50000.0]      # assumed: restarts at camera start, first frame a little later
    # USB receive latency, one-sided (assumed 0.1-3 ms, gamma distributed).
    usb_latency_min_ms: 0.1
    usb_latency_mean_ms: 0.6
    usb_latency_max_ms: 3.0
    usb_latency_shape: 2.0
    # Session time (s) at which the board reboots and micros() restarts at 0 (brown-out, DTR
    # reset); null: never. Off by default; tests switch it on to check reset detection.
    board_reset_at_s: null
