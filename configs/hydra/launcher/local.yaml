# Local sweeps in parallel processes (`-m ... hydra/launcher=local`).
defaults:
  - joblib

n_jobs: 2
