# A SLURM cluster through submitit: hydra/launcher=slurm, adjust partition/account.
# Each job is one CPU task; logs go to <sweep dir>/.submitit/<job id>/.
# The job's torch threads follow cpus_per_task (threads=0); `setup` gives the BLAS libraries
# the same count before Python starts (they read it once, at import).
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
setup:
  - export OMP_NUM_THREADS=${hydra.launcher.cpus_per_task} OPENBLAS_NUM_THREADS=${hydra.launcher.cpus_per_task} MKL_NUM_THREADS=${hydra.launcher.cpus_per_task}
