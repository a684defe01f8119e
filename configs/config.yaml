# fibercal: the composed configuration. Every stage reads this; override any key on the command
# line (`python -m pipeline.capture rig.seed=3`) or through make (`make capture ARGS="rig.seed=3"`).
defaults:
  - fibercal_schema
  - rig: twin
  - protocol: sweep
  - markers: default
  - model: fibercal
  - split: both
  # Closed-loop controllers (configs/controller/): none unless chosen, `controller=<name>`.
  - controller: null
  # The tactile jobs' settings (configs/tactile/), as tactile.tilt_fit and tactile.stickslip.
  - tactile@tactile.tilt_fit: tilt_fit
  - tactile@tactile.stickslip: stickslip
  - _self_

# One session name, or null for every session under paths.raw.
session: null
# Replace an existing output instead of refusing.
overwrite: false
# A command-line error shows its full traceback instead of one line (or HYDRA_FULL_ERROR=1).
debug: false
# The default data set `make all` builds on the twin: four sessions with their own seeds (and so
# their own pre-tension, geometry and friction draws).
sessions: [twin-s1, twin-s2, twin-s3, twin-s4]
# The protocol those sessions record (configs/protocol/mixed.yaml: sweep, random postures and
# presses in about a minute), whatever `protocol` a single `make capture` uses.
sessions_protocol: mixed
# Start each of those sessions with the session-calibration routine (protocol.calibrate): a rest
# and one slow close and release, which `make calibrate` adapts the models to.
sessions_calibrate: true
# The evaluation's error against the routine's length: make all records the mounting (the seed)
# of the first routine_sessions sessions again, once per length, holding only the routine (under
# paths.routines), and scores each routine on the session's rows after its own.
routine_sessions: 1
routine_lengths_s: [5, 10, 20, 40]
# The evaluation's calibration by touch: make all records the mounting of the first
# touch_sessions sessions again holding only the touch routine (under paths.routines), and
# scores each unseen session calibrated on it (reports/<run>/report.md, "Calibration by touch").
touch_sessions: 4
# make calibrate: label the routine with the Kinect (camera) or with what physics fixes (none).
labels: camera
# make session: after the routine, record `protocol` on the calibrated mounting (protocol=<p> on
# its command line sets it); promote=true copies a recorded session into the training sessions.
record_protocol: false
promote: false

# Name of the training run: outputs/<run>/ (train) and reports/<run>/ (evaluate).
run: ${model.name}-${split.kind}

# Training jobs: fits in n_jobs worker processes with n_threads torch threads each.
train:
  n_jobs: 2
  n_threads: 1
  progress: true

# Evaluation: baselines fitted on the run's folds, and the thesis recipe on the thesis's protocols.
evaluate:
  baselines: [thesis, linear, kinematics, gp, mlp]
  costly_targets: [theta_total_deg, force_n]   # gp and mlp only for these (time budget)
  gp_max_rows: 200           # the GP is fitted on a random subsample of this many training rows
  mlp_alphas: [1.0e-4, 1.0e-2, 1.0]
  mlp_hidden_units: 15
  mlp_max_rows: 600
  mlp_cv_folds: 3
  thesis_protocols: true
  thesis_epochs: 0             # 0: the recipe's own epoch cap (configs/model/thesis.yaml)
  n_jobs: 2
  plots: true
  seed: 0
  cache: true                # reuse identical baseline fits (<paths.outputs>/.baseline-cache)

paths:
  raw: data/raw
  interim: data/interim
  processed: data/processed
  outputs: outputs
  reports: reports
  models: models
  routines: data/routines
  sessions: data/sessions      # make session: one folder per session, never trained on

# Capture (pipeline/capture/): progress bar of recorded seconds; realtime paces the twin on the
# wall clock (simulated time = real time), as the rig runs.
capture:
  progress: true
  realtime: false

# Live view (pipeline/live.py, docs/live.md): the streams of capture, control and calibrate over
# foxglove-sdk's WebSocket server; open ws://localhost:8765 in Foxglove.
live:
  enabled: false
  host: 127.0.0.1
  port: 8765                 # in use: a warning names it and the view takes a free port
  image_hz: 10.0             # annotated frames (markers, joint angles) per second, at most
  queue_size: 8192           # waiting for the publisher thread; the oldest dropped beyond it
  client_backlog: 1024       # per client in the server; a slow client loses its oldest
  estimates: true            # capture: live estimates from the newest models in paths.models
  wait_for_client_s: 0.0     # wait up to this long for a client before starting

# Marker extraction (pipeline/extract/__init__.py): worker processes, frames per task.
extract:
  n_jobs: 2
  chunk_size: 128
  min_frames: 10
  progress: true
  mkv: null          # a k4arecorder .mkv to label alone: extract.mkv=recording.mkv

# Clock alignment (pipeline/align/__init__.py): fit tolerances and the largest gap interpolated across.
align:
  min_frames: 10
  window_s: 1.0                # windows whose minima trace each clock's lower envelope
  reset_tolerance_ms: 20.0     # one step's device-vs-host disagreement that means a reset
  max_drift_ppm: 20000.0       # beyond this a clock is not a clock
  max_residual_ms: 50.0
  max_resets: 10
  max_gap_s: {board: 0.05, motors: 0.1, stage: 0.2}
  rest_tail_fraction: 0.5      # I0 and the rest ticks from the last half of the rest phase
  tension_source: present_load # or load_cell: the tendon load cell's tension for the stretch
  load_tau_s: 0.05             # the present loads' causal low-pass before the stretch, s (0: as read)
  plot: true

# make export: a training run's networks -> models/<target>/<version>/ (docs/artifacts.md).
export:
  run: null            # run name under paths.outputs (or a path); null = the newest run
  targets: null        # null = every target of the run
  fold: deploy         # the fold trained on every row
  force: false         # new version even if the newest came from the same files
  range_margin_fraction: 0.05  # valid up to 5 % of the training range outside it
  std_widen_per_unit: 10.0     # std * (1 + 10 * excess in half-spans) outside the range
  stale_after_s: 0.1           # inputs older than this are stale (20 board samples at 200 Hz)

# make models (docs/artifacts.md): every version; models.show=<ref> shows one in detail,
# models.compare=[<ref>,<ref>] two side by side.
models:
  show: null
  compare: null

# make camera-intrinsics (docs/hardware.md): a UVC camera's intrinsics from views of a printed
# chessboard (or ChArUco board), written to rig.hardware.uvc.intrinsics_path for capture.
camera_intrinsics:
  source: camera             # or a folder of JPEG frames, or a video file of the views
  pattern: chessboard        # chessboard | charuco
  pattern_size: [9, 6]       # chessboard: inner corners per row, column; charuco: squares
  square_mm: 25.0            # measure the print
  marker_mm: 18.0            # charuco only
  aruco_dictionary: DICT_4X4_50
  views: 20                  # views with the board found, tilted and across the whole frame
  grab_interval_s: 1.0       # one view per second from the camera while the board is moved
  max_wait_s: 120.0
  max_rms_px: 1.0            # a worse fit is refused

# The marker tools (docs/pipeline.md): make markers-grab writes one camera frame, make
# markers-tune shows one frame's masks and detections under the markers.* thresholds given
# beside it, make markers-photos counts candidates on photographs that hold no markers.
markers_tune:
  image: null                # a JPEG/PNG, or a recording (k4arecorder .mkv, a session's .mcap)
  frame: 0                   # the recording's frame index
  out_path: null             # null: outputs/markers-tune/<image stem>[-<frame>].png
markers_grab:
  out_path: outputs/markers-grab/frame.jpg
  skip: 0                    # frames passed over first
markers_photos:
  images: []                 # JPEG frames read beside scikit-image's photographs

# What every stage that reads a table refuses (pipeline/validation.py, docs/pipeline.md): labels
# and readings outside the rig's ranges (configs/rig), a total that is not DIP + PIP + MCP,
# duplicated rows, a constant input, too few rows, a session without labels. Each allow_* turns
# its refusal into a warning naming the same session, row and column.
validation:
  allow_out_of_range: false
  allow_label_sum_mismatch: false
  allow_duplicate_rows: false
  allow_constant_inputs: false
  allow_few_rows: false
  allow_unlabelled: false
  allow_truncated: false       # train on a session whose recording was cut short (warned)
  min_rows: 10                 # rows a session needs (a third of a second of camera frames)

hydra:
  run:
    dir: outputs/hydra/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
