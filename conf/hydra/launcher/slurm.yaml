# A SLURM cluster through submitit: hydra/launcher=slurm, adjust partition/account.
# Each job is one CPU task; logs go to <sweep dir>/.submitit/<job id>/.
defaults:
  - submitit_slurm
timeout_min: 60
cpus_per_task: 1
mem_gb: 4
nodes: 1
tasks_per_node: 1
partition: null
account: null
array_parallelism: 64
setup: []
