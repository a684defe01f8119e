# fibercal: the composed configuration. Every stage reads this; override any key on the command
# line (`python -m pipeline.capture rig.seed=3`) or through make (`make capture ARGS="rig.seed=3"`).
defaults:
  - fibercal_schema
  - rig: sim
  - protocol: sweep
  - markers: default
  - model: seed
  - split: random
  # Closed-loop controllers (configs/controller/): none unless chosen, `controller=<name>`.
  - controller: null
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

hydra:
  run:
    dir: outputs/hydra/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
