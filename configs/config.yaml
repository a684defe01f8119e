# fibercal: the composed configuration. Every stage reads this; override any key on the command
# line (`python -m pipeline.capture rig.seed=3`) or through make (`make capture ARGS="rig.seed=3"`).
defaults:
  - fibercal_schema
  - rig: sim
  - protocol: sweep
  - markers: default
  - model: seed
  - split: random
  - _self_

# One session name, or null for every session under paths.raw.
session: null
# Replace an existing output instead of refusing.
overwrite: false
# The default data set `make all` builds on the twin: four sessions with their own seeds (and so
# their own pre-tension, geometry and friction draws).
sessions: [twin-s1, twin-s2, twin-s3, twin-s4]

paths:
  raw: data/raw
  interim: data/interim
  processed: data/processed
  outputs: outputs
  reports: reports
  models: models

# make export: a training run's networks -> models/<target>/<version>/ (README "Model artifacts").
export:
  run: null            # run name under paths.outputs (or a path); null = the newest run
  targets: null        # null = every target of the run
  fold: deploy         # the fold trained on every row
  force: false         # new version even if the newest came from the same files
  range_margin_fraction: 0.05  # valid up to 5 % of the training range outside it
  std_widen_per_unit: 10.0     # std * (1 + 10 * excess in half-spans) outside the range
  stale_after_s: 0.1           # inputs older than this are stale (20 board samples at 200 Hz)

hydra:
  run:
    dir: outputs/hydra/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
