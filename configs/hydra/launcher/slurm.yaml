# SLURM clusters through submitit (`-m ... hydra/launcher=slurm`); adjust partition and limits.
defaults:
  - submitit_slurm

timeout_min: 60
cpus_per_task: 2
mem_gb: 8
nodes: 1
tasks_per_node: 1
partition: null
