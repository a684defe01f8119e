# make all (pipeline/run_all/): the config every stage reads, and no Hydra job record or log of
# its own: each stage it runs reports on the terminal and in its own outputs.
defaults:
  - config
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled
  - _self_

hydra:
  output_subdir: null
  run:
    dir: .
