# fibercal: the composed configuration. Every stage reads this; override any key on the command
# line (`python -m pipeline.capture rig.seed=3`) or through make (`make capture ARGS="rig.seed=3"`).
defaults:
  - fibercal_schema
  - rig: sim
  - protocol: sweep
  - markers: default
  - model: fibercal
  - split: both
  - _self_

# One session name, or null for every session under paths.raw.
session: null
# Replace an existing output instead of refusing.
overwrite: false
# The default data set `make all` builds on the twin: four sessions with their own seeds (and so
# their own pre-tension, geometry and friction draws).
sessions: [twin-s1, twin-s2, twin-s3, twin-s4]

# Name of the training run: outputs/<run>/ (train) and reports/<run>/ (evaluate).
run: ${model.name}-${split.kind}

# Training jobs: fits in n_jobs worker processes with n_threads torch threads each.
train:
  n_jobs: 2
  n_threads: 1
  progress: true

# Evaluation: baselines fitted on the run's folds, and the seed recipe on the seed's protocols.
evaluate:
  baselines: [seed, linear, kinematics, gp, mlp]
  costly_targets: [theta_total_deg, force_n]   # gp and mlp only for these (time budget)
  gp_max_rows: 300           # the GP is fitted on a random subsample of this many training rows
  mlp_alphas: [1.0e-4, 1.0e-2, 1.0]
  mlp_hidden_units: 15
  mlp_max_rows: 1000
  mlp_cv_folds: 3
  seed_protocols: true
  seed_epochs: 0             # 0: the recipe's own epoch cap (configs/model/seed.yaml)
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

hydra:
  run:
    dir: outputs/hydra/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
