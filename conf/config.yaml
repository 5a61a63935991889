# The default job, the README's main one: the paper's grid case -- a Gaussian field on a
# 10 x 10 grid, the first 30 robots read at 10 Hz for 50 s, reconstructed by the library's
# fastest exact route (solver=auto). `python -m torchfield --cfg job` prints the config.
defaults:
  - config_schema        # the structured config (torchfield/app/config.py): types every key
  - _self_
  - network: grid
  - field: gaussian
  - sensors: first
  - solver: auto
  - propagator: auto
  - noise: none
  - motion: none         # none | random_waypoint | lawnmower: links follow proximity
  - hydra: default
  - experiment: null     # conf/experiment/*.yaml: named runs, e.g. experiment=paper_chain

mode: reconstruct        # reconstruct | observability (the observability figures)
T: 50.0                  # observation horizon, s
rate: 10.0               # sampling rate, Hz (M = round(T * rate) steps)
lam: 1.0e-6              # Tikhonov weight, or a rule that chooses it from the data:
                         # gcv | discrepancy | lcurve | evidence (with solver=direct or auto)
prior: zero              # zero (the paper) | consensus (the accessible mean at t = T)
dtype: float64           # float64 | float32
device: cpu              # cpu | cuda | cuda:<i> | mps
seed: 0                  # measurement noise, random sensors, random geometric graphs
threads: 0               # torch intra-op threads per job; 0 = max(1, cores // parallel jobs)
exact_max_n: 2500        # direct solve for dist_to_exact up to this N
plot: true               # write field.png
loss: 0.0                # fraction of samples lost (SPEC §9), seeded by seed
loss_burst: 1.0          # mean run of lost samples (1: i.i.d. loss)
posterior: false         # posterior std of every robot (needs noise.sigma > 0)
resume: false            # with the same hydra.sweep.dir: skip jobs finished before
